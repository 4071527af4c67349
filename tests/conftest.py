"""Test-session setup.

- Eight host CPU devices, so the evaluator's sharding over a device mesh is tested here (on one
  device it is a no-op). Set before JAX is imported by any test module.
- A persistent compilation cache in a fresh temporary directory: tests that build the same program
  (a sweep and its resumed continuation) compile it once per session.
"""

import os
import tempfile

_FLAG = "--xla_force_host_platform_device_count=8"
if _FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="mjx_cf_test_jax_cache_"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
