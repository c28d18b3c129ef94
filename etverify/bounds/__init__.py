"""Certified bounds: interval and affine arithmetic over jaxprs, branch and bound, the set
``S(R)`` of eqn:lip_gamma, the claim's ``L(R)`` verdict, the theorems' constants and ``T``.
"""

from etverify.bounds import _rules_arith, _rules_logic, interval  # noqa: F401  (register the interval rules)
from etverify.bounds._affine import ROUND, Affine, from_box, from_interval
from etverify.bounds._affine_rules import AFFINE_RULES, affine_inclusion, eval_jaxpr_affine
from etverify.bounds._bnb import CHUNK, REFERENCE_SETS, BnBResult, branch_and_bound
from etverify.bounds._constants import (
    Bound,
    Constants,
    closed_loop_error,
    compute_constants,
    delta_min,
    initial_radius,
    input_rate_bound,
    jacobian_norm_bound,
    matrix_norm2_upper,
    reference_rate_bound,
)
from etverify.bounds._interpreter import (
    INCLUSION_RULES,
    UnsupportedPrimitiveError,
    eval_closed_jaxpr_interval,
    eval_jaxpr_interval,
    is_interval,
    natural_inclusion,
    register,
)
from etverify.bounds._interval_ops import Interval
from etverify.bounds._lipschitz import (
    LipschitzBracket,
    certified_violation,
    lipschitz_bracket,
    lipschitz_gap,
    pair_search,
    x_box,
)
from etverify.bounds._lipschitz_verdict import (
    ROUNDING_RTOL,
    check_lipschitz_claim,
    find_counterexample,
    lipschitz_claim_verdict,
    lipschitz_verdict,
    replay_counterexample,
)
from etverify.bounds._ltable import CertifiedLTable, certified_lipschitz_table
from etverify.bounds._refset import ReferenceSet
from etverify.bounds._sets import (
    CoveredSet,
    certified_d,
    covered_set,
    inside_fn,
    sample_set,
    set_params,
    xt_half_widths,
)
from etverify.bounds._theorems import (
    decrease_check,
    smallest_admissible_r,
    theorem1_T,
    theorem2_T,
    theorem3_T,
)

__all__ = [
    "AFFINE_RULES",
    "Affine",
    "BnBResult",
    "Bound",
    "CHUNK",
    "CertifiedLTable",
    "Constants",
    "CoveredSet",
    "INCLUSION_RULES",
    "Interval",
    "LipschitzBracket",
    "REFERENCE_SETS",
    "ROUND",
    "UnsupportedPrimitiveError",
    "affine_inclusion",
    "branch_and_bound",
    "certified_d",
    "certified_lipschitz_table",
    "certified_violation",
    "check_lipschitz_claim",
    "lipschitz_claim_verdict",
    "ReferenceSet",
    "ROUNDING_RTOL",
    "closed_loop_error",
    "compute_constants",
    "covered_set",
    "decrease_check",
    "delta_min",
    "eval_closed_jaxpr_interval",
    "eval_jaxpr_affine",
    "eval_jaxpr_interval",
    "find_counterexample",
    "from_box",
    "from_interval",
    "initial_radius",
    "input_rate_bound",
    "inside_fn",
    "interval",
    "is_interval",
    "jacobian_norm_bound",
    "lipschitz_bracket",
    "lipschitz_gap",
    "lipschitz_verdict",
    "matrix_norm2_upper",
    "natural_inclusion",
    "pair_search",
    "reference_rate_bound",
    "register",
    "replay_counterexample",
    "sample_set",
    "set_params",
    "smallest_admissible_r",
    "theorem1_T",
    "theorem2_T",
    "theorem3_T",
    "x_box",
    "xt_half_widths",
]
