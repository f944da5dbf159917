"""JAX as cdpr_jax uses it: imported once, before any cdpr_jax module computes anything.

Every subpackage that uses JAX imports this module first (in its ``__init__``), so float64
is switched on before cdpr_jax creates a JAX array. YNNPACK fusions are turned off by
``import cdpr_jax`` itself, before this module imports jax (`cdpr_jax._xla_flags`: XLA
reads XLA_FLAGS when JAX first computes; a script that has computed with JAX first gets a
warning).
`import cdpr_jax` alone imports no JAX (the settings and the package's names load on first
use).
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

__all__ = ["jax"]
