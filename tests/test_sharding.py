"""Sharded evaluation (issue 7): 4 simulated CPU devices give the numbers of one device."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

import corpus
import ccjax
from ccjax._eval.sharding import evaluate_sharded, query_mesh

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    sys.path.insert(0, {tests!r})
    import ccjax
    import corpus
    from ccjax._eval.sharding import evaluate_sharded
    assert len(jax.devices()) == 4, jax.devices()
    c = corpus.capped_prism()
    s = ccjax.Surface(ccjax.Cage(c.vertices, c.faces))
    rng = np.random.default_rng(0)
    Q = 4099                                   # not a multiple of 4: padding path
    f = rng.integers(0, s.num_ptex, Q)
    u, v = rng.random(Q), rng.random(Q)
    u[:8] = v[:8] = 0.0                        # extraordinary vertices included
    a = evaluate_sharded(s, f, u, v, order=2)
    spec = a.position.sharding
    b = s.evaluate(f, u, v, order=2)           # one device
    out = {{}}
    for k in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
        out[k] = np.asarray(getattr(a, k))
        ref = np.asarray(getattr(b, k))
        d = float(np.max(np.abs(out[k] - ref)))
        # same kernel, same per-query arithmetic; XLA may fuse the partitioned program
        # differently, so allow a few ulp (measured here: 0 for positions and derivatives,
        # <= 2.2e-16 for normals)
        assert d <= 1e-14 * max(1.0, float(np.max(np.abs(ref)))), (k, d)
        print(k, d)
    np.savez({out!r}, f=f, u=u, v=v, **out)
    print("ok", len(jax.devices()), spec)
""")


def test_four_simulated_devices_match_one(tmp_path):
    out = tmp_path / "sharded.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run([sys.executable, "-c", SCRIPT.format(tests=str(ROOT / "tests"), out=str(out))],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ok 4" in r.stdout, r.stdout
    z = np.load(out, allow_pickle=False)
    c = corpus.capped_prism()
    s = ccjax.Surface(ccjax.Cage(c.vertices, c.faces))
    ref = s.evaluate(z["f"], z["u"], z["v"], order=2)   # this process: one device
    for k in ("position", "du", "dv", "duu", "duv", "dvv", "normal"):
        np.testing.assert_allclose(z[k], np.asarray(getattr(ref, k)), rtol=0, atol=1e-14)


def test_single_device_mesh():
    c = corpus.capped_prism()
    s = ccjax.Surface(ccjax.Cage(c.vertices, c.faces))
    f = np.arange(s.num_ptex)
    u = np.full(f.size, 0.25)
    a = evaluate_sharded(s, f, u, u, order=1, mesh=query_mesh())
    b = s.evaluate(f, u, u, order=1)
    np.testing.assert_array_equal(np.asarray(a.du), np.asarray(b.du))
    import pytest

    with pytest.raises(ValueError, match="out of range"):
        evaluate_sharded(s, [s.num_ptex], [0.5], [0.5])
    with pytest.raises(ValueError, match="empty"):
        evaluate_sharded(s, np.zeros(0, int), np.zeros(0), np.zeros(0))
