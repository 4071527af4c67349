"""Host-side cost of one `wp.launch` (dim 1, so the kernel's work is negligible), as a proxy for
what Warp graph mode "none" pays per launch: 3 and 30 array arguments (MuJoCo Warp's kernels
take tens). On a GPU host the CUDA launch replaces the CPU run of the kernel.
    PYTHONPATH=/path/to/warp-lang python docs/results/warp_cpu_2026-12-20/launch_cost.py
"""

import time

import warp as wp


@wp.kernel
def k3(a: wp.array(dtype=float), b: wp.array(dtype=float), x: float):
    i = wp.tid()
    b[i] = a[i] * x


@wp.kernel
def k30(a0: wp.array(dtype=float), a1: wp.array(dtype=float), a2: wp.array(dtype=float), a3: wp.array(dtype=float), a4: wp.array(dtype=float), a5: wp.array(dtype=float), a6: wp.array(dtype=float), a7: wp.array(dtype=float), a8: wp.array(dtype=float), a9: wp.array(dtype=float), a10: wp.array(dtype=float), a11: wp.array(dtype=float), a12: wp.array(dtype=float), a13: wp.array(dtype=float), a14: wp.array(dtype=float), a15: wp.array(dtype=float), a16: wp.array(dtype=float), a17: wp.array(dtype=float), a18: wp.array(dtype=float), a19: wp.array(dtype=float), a20: wp.array(dtype=float), a21: wp.array(dtype=float), a22: wp.array(dtype=float), a23: wp.array(dtype=float), a24: wp.array(dtype=float), a25: wp.array(dtype=float), a26: wp.array(dtype=float), a27: wp.array(dtype=float), a28: wp.array(dtype=float), a29: wp.array(dtype=float)):  # fmt: skip
    i = wp.tid()
    a0[i] = a1[i] + a29[i]


def per_launch(kernel, inputs, n):
    wp.launch(kernel, dim=1, inputs=inputs, device="cpu")  # compile / load
    t = time.perf_counter()
    for _ in range(n):
        wp.launch(kernel, dim=1, inputs=inputs, device="cpu")
    return (time.perf_counter() - t) / n * 1e6


wp.init()
a = [wp.zeros(1, dtype=float, device="cpu") for _ in range(30)]
print(f"{per_launch(k3, [a[0], a[1], 2.0], 20000):.1f} us per wp.launch, 3 arguments")
print(f"{per_launch(k30, a, 10000):.1f} us per wp.launch, 30 array arguments")
