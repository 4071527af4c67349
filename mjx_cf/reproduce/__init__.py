"""``python -m mjx_cf.reproduce``: the paper's tables and figures regenerated with mjx_cf.

One module per stage::

    presets      named, frozen run sizes (tiny / quick / full)
    paper        the paper's numbers, transcribed with their table and row
    experiments  plan: preset -> sweeps (evaluate.sweep units), validation vs evaluation trials
    execute      run: the sweeps through evaluate.sweep.run, resumable chunk stores, time budget
    tuning       select: omega per head on the validation trials only
    analysis     tables: our numbers (Wilson intervals) beside the paper's, paired McNemar tests
    claims       verdicts: reproduced / not reproduced / reversed, by stated rules
    report       REPRODUCTION.md, results.json, tables, figures
    pipeline     the whole thing as one call (``reproduce``); ``__main__`` is its thin CLI
"""

from mjx_cf.reproduce.pipeline import Outcome, reproduce
from mjx_cf.reproduce.presets import PRESETS, Preset, PresetError, get_preset

__all__ = ["PRESETS", "Outcome", "Preset", "PresetError", "get_preset", "reproduce"]
