"""Policies: tokenizer, Flax NNX models (VLA / VA, L1 or flow head), LoRA, datasets, training.

Modules (import what you need; ``tokenizer`` and ``dataset`` need only numpy):

* ``tokenizer``: ``tokenize(text) -> i32[24]``, ``tokenize_batch``, ``NULL_TOKENS``.
* ``config``: ``ModelConfig``, ``TrainConfig``, ``RunConfig``, presets, dotted overrides.
* ``model``: ``make_model``, ``apply_chunk``, ``encode``, ``velocity``, ``flow_sample``,
  ``policy_fn``, ``loss_fn``.
* ``lora``: ``init_lora``, ``merge_lora``.
* ``dataset``: ``save_dataset``, ``load_dataset``, ``make_synthetic_dataset``.
* ``training``: ``train``, ``make_run_config``, ``make_train_step``.
* ``checkpoint``: ``load_policy``, ``export_policy``, ``CheckpointError``.
"""
