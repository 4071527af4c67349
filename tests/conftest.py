"""Test-session setup: four host CPU devices, so the evaluator's sharding over a device mesh is
tested here (on one device it is a no-op). Set before JAX is imported by any test module."""

import os

_FLAG = "--xla_force_host_platform_device_count=4"
if _FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
