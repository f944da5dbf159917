"""The package's top level: its names load on first use, JAX only when one needs it, and
float64 and the XLA flags are set before cdpr_jax creates a JAX array."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path


def _python(code: str, env_flags: str = "") -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter from the repository root (XLA_FLAGS as given)."""
    env = {**os.environ, "XLA_FLAGS": env_flags}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=Path(__file__).resolve().parents[2],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_top_level_imports_no_jax_and_loads_names_on_use():
    done = _python("""\
        import os, sys
        import cdpr_jax as cj
        from cdpr_jax.settings import ControllerSettings
        assert "jax" not in sys.modules
        # the flag is set by the import itself, before jax loads and reads XLA_FLAGS
        assert os.environ["XLA_FLAGS"] == "--xla_cpu_experimental_ynn_fusion_type="
        assert set(cj.__all__) <= set(dir(cj)) and "simulate" in cj.__all__
        assert cj.ControllerSettings is ControllerSettings
        simulate = cj.simulate
        from cdpr_jax.engine.simulate import simulate as defined
        assert simulate is defined
        import jax, jax.numpy as jnp
        assert jax.config.jax_enable_x64 and jnp.ones(2).dtype == jnp.float64
        assert "--xla_cpu_experimental_ynn_fusion_type=" in os.environ["XLA_FLAGS"]
        for name in cj.__all__:
            getattr(cj, name)
        try:
            cj.no_such_name
        except AttributeError as exc:
            assert "no_such_name" in str(exc)
        else:
            raise AssertionError("no AttributeError")
        """)
    assert done.returncode == 0, done.stderr


def test_a_module_imported_directly_gets_float64():
    # no `cdpr_jax.<name>` first: the subpackage's import switches float64 on
    done = _python("""\
        from cdpr_jax.physics.kinematics import make_pose
        import jax, numpy as np
        pose = make_pose(np.zeros(3))
        assert jax.config.jax_enable_x64 and pose.position.dtype == np.float64
        """)
    assert done.returncode == 0, done.stderr


def test_the_ynn_flag_is_left_alone_when_xla_flags_names_it():
    done = _python(
        """\
        import os, cdpr_jax
        cdpr_jax.simulate
        flags = os.environ["XLA_FLAGS"]
        assert flags == "--xla_cpu_experimental_ynn_fusion_type=fusion", flags
        """,
        env_flags="--xla_cpu_experimental_ynn_fusion_type=fusion",
    )
    assert done.returncode == 0, done.stderr


def test_computing_with_jax_first_warns_that_the_flags_come_too_late():
    # XLA reads XLA_FLAGS when JAX starts its backends (its first computation): a flag set
    # later has no effect; one set after a bare `import jax` does
    early = _python("""\
        import warnings
        warnings.simplefilter("error")
        import jax
        import cdpr_jax
        cdpr_jax.use_host_devices(2)
        assert len(jax.devices()) == 2
        """)
    assert early.returncode == 0, early.stderr
    done = _python("""\
        import warnings
        import jax
        jax.numpy.ones(1) + 1  # the backend starts: XLA has read XLA_FLAGS
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            import cdpr_jax
            cdpr_jax.use_host_devices(2)
        texts = [str(w.message) for w in seen if issubclass(w.category, RuntimeWarning)]
        assert len(texts) == 2, texts
        assert all("JAX had already computed" in t and "no effect" in t for t in texts), texts
        assert "YNNPACK" in texts[0] and "host devices" in texts[1], texts
        assert len(jax.devices()) == 1
        """)
    assert done.returncode == 0, done.stderr
    quiet = _python("""\
        import warnings
        warnings.simplefilter("error")
        import cdpr_jax
        cdpr_jax.use_host_devices(2)
        import jax
        assert len(jax.devices()) == 2
        cdpr_jax.simulate
        """)
    assert quiet.returncode == 0, quiet.stderr
