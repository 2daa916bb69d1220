"""The machine a benchmark ran on, for its report (imported by the benchmark scripts)."""

import os
import platform


def machine() -> str:
    """CPU model, core count, load average at the time, and JAX's version and platform."""
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return (f"{cpu}, {os.cpu_count()} cores, load average {load:.1f}; "
            f"jax {jax.__version__} ({jax.devices()[0].platform})")
