"""One compile for every device (`cdpr_jax.engine._programs`): the program loaded onto the
second device computes the same bits there as jit's own program for that device, in a first
process (fresh compile), in a later one (JAX's persistent cache for the first device, the
folder of programs for the second), with a damaged file, and with the cache off.

Each case runs in a process of its own with two XLA host devices (the test process has
one); the program is small (a few matrix products and a PRNG draw in a scan)."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

from cdpr_jax.engine import _programs
from tests.helpers import ROOT

_SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from cdpr_jax._cache import use_compilation_cache
from cdpr_jax.engine import _programs

jax.config.update("jax_enable_x64", True)
if sys.argv[1] != "off":
    use_compilation_cache(sys.argv[1])
d0, d1 = jax.devices()

def f(x, y, key):
    def body(c, i):
        c = jnp.tanh(c @ y) + jax.random.uniform(jax.random.fold_in(key, i), c.shape)
        return c, c.sum()
    return jax.lax.scan(body, x, jnp.arange(4))

fn = jax.jit(f)
rng = np.random.default_rng(0)
x, y = rng.standard_normal((16, 16)), rng.standard_normal((16, 16)) / 4
args = [jax.device_put((x, y, jax.random.key(7)), d) for d in (d0, d1)]
programs, seconds = _programs.programs_for(fn, args, [d0, d1])
got = [programs[d](*args[d]) for d in range(2)]
# jit's own program for device 1 (it also puts device 1's program into JAX's cache)
ref = jax.jit(f)(*args[1]) if sys.argv[2] == "ref" else got[1]
again, again_s = _programs.programs_for(fn, args, [d0, d1])
try:
    programs[1](*args[0])
    wrong_device = "accepted"
except ValueError as err:
    wrong_device = "sharding" if "sharding" in str(err) else str(err)
print(json.dumps({
    "stats": _programs.compile_stats(),
    "devices": [str(next(iter(g[0].devices()))) for g in got],
    "same_as_jit": bool(np.array_equal(np.asarray(got[1][0]), np.asarray(ref[0]))
                        and np.array_equal(np.asarray(got[1][1]), np.asarray(ref[1]))),
    "same_across_devices": bool(np.array_equal(np.asarray(got[0][0]), np.asarray(got[1][0]))),
    "kept": again_s == 0.0 and all(a is b for a, b in zip(again, programs)),
    "wrong_device": wrong_device,
}))
"""


def _run(cache: str, ref: bool = True) -> dict:
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT, cache, "ref" if ref else "-"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _check_results(r: dict) -> None:
    assert r["devices"] == ["cpu:0", "cpu:1"]
    assert r["same_as_jit"] and r["same_across_devices"]
    assert r["kept"]
    assert r["wrong_device"] == "sharding"


def test_one_compile_loaded_onto_the_second_device(tmp_path):
    cache = tmp_path
    first = _run(str(cache))
    _check_results(first)
    assert first["stats"] == {"compiled": 1, "loaded": 1}
    assert len(list((cache / "cdpr-jax-programs").glob("*.bin"))) == 1

    # a new process: JAX's cache serves device 0, the folder of programs device 1
    later = _run(str(cache))
    _check_results(later)
    assert later["stats"] == {"compiled": 1, "loaded": 1}


def test_a_damaged_file_is_compiled_again_and_replaced(tmp_path):
    """Without jit's reference program, JAX's cache never holds device 1's program: with the
    file damaged, device 1 compiles its own, and that fresh compile writes the file again."""
    cache = tmp_path
    assert _run(str(cache), ref=False)["stats"] == {"compiled": 1, "loaded": 1}
    (stored,) = (cache / "cdpr-jax-programs").glob("*.bin")
    stored.write_bytes(b"not a program")
    r = _run(str(cache), ref=False)
    _check_results(r)
    assert r["stats"] == {"compiled": 2, "loaded": 0}
    assert stored.read_bytes() != b"not a program"
    again = _run(str(cache), ref=False)
    _check_results(again)
    assert again["stats"] == {"compiled": 1, "loaded": 1}


def test_without_the_persistent_cache_the_compile_is_shared_in_memory():
    r = _run("off")
    _check_results(r)
    assert r["stats"] == {"compiled": 1, "loaded": 1}


def test_jax_clear_caches_forgets_the_programs():
    """A long-lived process frees its compiled programs with `jax.clear_caches()` (README):
    the programs kept here go too, and the next call makes them again."""
    fn = jax.jit(lambda x: jnp.cos(x) * 2.0)
    dev = jax.devices()[0]
    args = [(jax.device_put(np.arange(3.0), dev),)]
    (program,), seconds = _programs.programs_for(fn, args, [dev])
    np.testing.assert_array_equal(np.asarray(program(*args[0])), np.cos(np.arange(3.0)) * 2.0)
    assert seconds > 0 and _programs.programs_for(fn, args, [dev]) == ([program], 0.0)
    jax.clear_caches()
    (again,), seconds = _programs.programs_for(fn, args, [dev])
    assert again is not program and seconds > 0
