"""Safety: kinematic model and barrier, the filter Ψ, the expiration time φ and the table T (SEO.md §3–§4).

Per tick the daemon calls `SafetyFilter.filter_beta` (Ψ) and `ExpirationTable.delta_max` (T); the
evaluation uses `true_delta_max` / `phi_np` (φ computed directly) as the oracle.
"""

from seod.safety.expiration import phi, phi_np, true_delta_max
from seod.safety.filter import FilterResult, SafetyFilter
from seod.safety.model import barrier, beta_from_steering, beta_max, r_min, steering_from_beta
from seod.safety.table import ExpirationTable, LutError, default_table, load_table
from seod.safety.table_build import build_table

__all__ = [
    "ExpirationTable",
    "FilterResult",
    "LutError",
    "SafetyFilter",
    "barrier",
    "beta_from_steering",
    "beta_max",
    "build_table",
    "default_table",
    "load_table",
    "phi",
    "phi_np",
    "r_min",
    "steering_from_beta",
    "true_delta_max",
]
