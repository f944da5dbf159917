"""JAX as cdpr_jax uses it: imported once, before any cdpr_jax module computes anything.

Every subpackage that uses JAX imports this module first (in its ``__init__``), so float64
is switched on before cdpr_jax creates a JAX array, and YNNPACK fusions are turned off
unless XLA_FLAGS says otherwise (see `cdpr_jax._xla_flags`; the flag counts only if it is
set before JAX starts its backend, at the first computation). `import cdpr_jax` alone does
neither: it imports no JAX (the settings and the package's names load on first use).
"""

from __future__ import annotations

from cdpr_jax._xla_flags import disable_ynn_fusions

disable_ynn_fusions()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__all__ = ["jax"]
