"""`python -m mjx_cf.sweep` end to end, as a user runs it (short horizon): the run writes its
report and records; a run killed after some chunks continues with `--resume` and ends with the
same records as an uninterrupted run (in one process: on the programs the earlier runs compiled);
the single-branch variants share one compiled program, and so do the two-branch variants; the
programs kept across sweeps are keyed on everything they bake in (seed, horizon, trials)."""

from __future__ import annotations

import csv
import dataclasses
import json
import shlex

import pytest

from mjx_cf import bundle, sweep, sweep_args
from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.policies import checkpoint as ckpt

ARGS = [
    "--suite", "libero_cf_spatial", "--trials", "1", "--guidance", "none", "vision_only", "tf", "--omega", "0,2",
    "--max-steps", "24", "--chunk-size", "8", "--seed", "5",
]  # fmt: skip
CHUNKS = 2 + 2 + 4  # none, vision_only: 15 trials each (omega 1 only); tf: 15 x 2 omegas; 8 a chunk


class Killed(Exception):
    pass


def _rows(run_dir):
    with open(run_dir / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    return sorted(
        rows, key=lambda r: (r["guidance"], int(r["task_index"]), float(r["omega"]), int(r["seed"]))
    )


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    return tmp_path_factory.mktemp("sweep") / "full"


def test_sweep_end_to_end(uninterrupted, capsys):
    assert sweep.main([*ARGS, "--out", str(uninterrupted)]) == 0
    printed = capsys.readouterr().out
    # one program for the single-branch variants (a traced modality mask), one for the two-branch
    assert "(2 compiled programs," in printed
    # the bundled L1 VLA reads 40 token ids (20 words): no CF-Spatial instruction is cut
    # (test_an_instruction_read_cut_short_is_named: the note for a policy that cuts one)
    assert "is read as its first" not in printed
    for name in ("results.json", "trials.csv", "report.md", "run.json"):
        assert (uninterrupted / name).is_file(), name
    rows = _rows(uninterrupted)
    assert len(rows) == 15 + 15 + 30
    assert {r["guidance"] for r in rows} == {"none", "vision_only", "tf"}
    # the recorded command is the one that ran, pasteable into a shell
    command = json.loads((uninterrupted / "results.json").read_text())["config"]["command"]
    assert shlex.split(command) == [
        "python",
        "-m",
        "mjx_cf.sweep",
        *ARGS,
        "--out",
        str(uninterrupted),
    ]
    # and the weights it ran: the bundled VLA (tf uses it for both branches), as stored
    weights = json.loads((uninterrupted / "results.json").read_text())["config"]["checkpoints"]
    vla = str(sweep_lib.CHECKPOINT_DIR / "vla_l1")
    assert list(weights) == [vla]
    _, step, meta = ckpt.read_metadata(vla)
    bundled = bundle.read_record(sweep_lib.CHECKPOINT_DIR)["l1"]
    assert weights[vla] == {
        "step": step,
        "stored_dtype": bundled.get("export_dtype", "float32"),
        "checksum": meta["checksums"]["policy"],
    }


def test_killed_run_resumes_to_the_same_records(uninterrupted, tmp_path, monkeypatch, capsys):
    out = tmp_path / "killed"
    real = sweep_args.ChunkStore.write_chunk
    written = []

    def write_then_die(self, index, records, meta=None):
        if len(written) == 3:
            raise Killed("simulated kill while chunk 4 runs")
        written.append(index)
        return real(self, index, records, meta)

    monkeypatch.setattr(sweep_args.ChunkStore, "write_chunk", write_then_die)
    with pytest.raises(Killed):
        sweep.main([*ARGS, "--out", str(out)])
    store = sweep_args.ChunkStore(out)
    assert sorted(store.completed_chunks()) == sorted(written)  # nothing half-written counts
    assert not list(out.rglob("*.tmp*"))
    monkeypatch.setattr(sweep_args.ChunkStore, "write_chunk", real)
    # the same command without --resume is refused (nothing lost), with --resume it continues
    assert sweep.main([*ARGS, "--out", str(out)]) == 2
    capsys.readouterr()
    assert sweep.main([*ARGS, "--out", str(out), "--resume"]) == 0
    # same trials and protocol in the same process: the programs compiled before are reused
    assert "(0 compiled programs, 2 kept from an earlier sweep," in capsys.readouterr().out
    assert sorted(store.completed_chunks()) == list(range(CHUNKS))
    assert _rows(out) == _rows(uninterrupted)
    # a resume with another protocol is refused, naming the key
    capsys.readouterr()
    assert sweep.main([*ARGS, "--max-steps", "30", "--out", str(out), "--resume"]) == 2
    assert "max_steps" in capsys.readouterr().err


@pytest.mark.parametrize("overlap", [True, False], ids=["overlapping", "warp_on_a_gpu"])
def test_chunks_run_while_other_programs_still_compile(uninterrupted, monkeypatch, overlap):
    """The sweep writes each chunk once its own program is built: a run whose two-branch
    program never finishes compiling (here its compile fails, as a time limit would cut it off)
    has still written the single-branch chunks, with the uninterrupted run's records. Where
    compiles may not overlap a run (`warp_backend.compiles_may_overlap_runs`: Warp on a GPU)
    every compile comes first, so the same run writes none."""
    monkeypatch.setattr(sweep_lib.warp_backend, "compiles_may_overlap_runs", lambda impl: overlap)
    units = sweep_lib.plan(
        ["libero_cf_spatial"], ["l1"], ["none", "vision_only", "tf"], [0.0, 2.0], 1, 8,
        cache=sweep.PROGRAMS,
    )  # fmt: skip
    # the module's sweep compiled both programs: keep the single-branch one, rebuild the other
    two_branch = sweep_lib.program_of("tf")
    evaluators = {k: ev for k, ev in sweep.PROGRAMS.evaluators.items() if k[2] != two_branch}
    real = sweep_lib.Evaluator.compile

    def cut_off(self, *a, **k):
        if any(ev is self for key, ev in evaluators.items() if key[2] == two_branch):
            raise Killed("the two-branch program's compile was cut off")
        return real(self, *a, **k)

    monkeypatch.setattr(sweep_lib.Evaluator, "compile", cut_off)
    written = {}
    cfg = lambda m: RolloutConfig(max_steps=min(m, 24), wait_steps=10, replan=4)  # noqa: E731
    with pytest.raises(Killed):
        sweep_lib.run(units, set(range(CHUNKS)), written.__setitem__, 8, 5, cfg,
                      evaluators=evaluators)  # fmt: skip
    if not overlap:
        assert written == {}
        return
    assert sorted(written) == [0, 1, 2, 3]  # none and vision_only: 15 trials each, 8 a chunk
    fields = ("guidance", "task_index", "seed", "first_touched", "faithful_success")
    got = [tuple(str(r[f]).lower() for f in fields) for recs in written.values() for r in recs]
    want = [tuple(r[f] for f in fields) for r in _rows(uninterrupted) if r["guidance"] != "tf"]
    assert sorted(got) == sorted(want)  # trials.csv writes booleans as true / false


def test_an_instruction_read_cut_short_is_named():
    """The sweep names each instruction a unit's policy reads cut short, with the words it
    misses: at 24 token ids (12 words) one CF-Spatial instruction loses its last word; at the
    bundled L1 VLA's 40 none does."""
    (unit,) = sweep_lib.plan(["libero_cf_spatial"], ["l1"], ["none"], [1.0], 1, 8)
    assert unit.cond.config.max_tokens == 40
    assert not sweep_lib.truncated_instructions([unit])
    short = dataclasses.replace(
        unit.cond, config=dataclasses.replace(unit.cond.config, max_tokens=24)
    )
    (line,) = sweep_lib.truncated_instructions([dataclasses.replace(unit, cond=short)])
    assert "next to the cookie box and place it on the plate' is read as its first 12 words" in line
    assert "(without 'plate')" in line and "(model.max_tokens=24)" in line


def test_kept_programs_are_keyed_on_what_they_bake_in():
    """Builds evaluators (no compiling) through a ProgramCache as `sweep.main` does: the same
    sweep again adds none, nor does another seed (an input of the program), another horizon adds
    its own, and trials pushed out of the cache take their evaluators with them."""
    cache = sweep_lib.ProgramCache(max_trial_sets=4)  # a plan here uses 2: omega 1, omegas 0,2

    def keys(seed=5, max_steps=24, trials=1):
        units = sweep_lib.plan(
            ["libero_cf_spatial"], ["l1"], ["none", "tf"], [0.0, 2.0], trials, 8, cache=cache
        )
        cfg = RolloutConfig(max_steps=max_steps, wait_steps=2, replan=4)
        sweep_lib.new_evaluators(units, set(range(8)), 8, seed, lambda m: cfg, cache.evaluators)
        return set(cache.evaluators)

    first = keys()
    assert len(first) == 2  # single-branch + two-branch
    assert keys() == first
    assert keys(seed=6) == first
    assert len(keys(max_steps=30)) == 4
    keys(trials=2)  # a second plan: both kept
    assert len(cache.evaluators) == 6
    keys(trials=3)  # a third: the first plan's trial sets and their 6 evaluators go
    assert len(cache.evaluators) == 4 and not set(cache.evaluators) & first
