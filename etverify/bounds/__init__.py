"""Certified bounds: interval and affine arithmetic over jaxprs, branch and bound, the set
``S(R)`` of eqn:lip_gamma, the claim's ``L(R)`` verdict, the theorems' constants and ``T``, and
:func:`bounds_report`, all of it for one problem (``etverify bounds``).

Also the building blocks the later stages share: natural inclusions of a function
(:func:`natural_inclusion`, :func:`affine_inclusion`, :func:`scalar_inclusion`), the
reference at its own times (:func:`reference_rates`, :func:`reference_state_cells`,
:func:`mode_hull`, :func:`switch_brackets`, :func:`switches_in`).
"""

from . import _rules_arith, _rules_logic  # noqa: F401  (register the interval rules)
from . import interval as interval
from ._affine import Affine as Affine
from ._affine import from_box as affine_from_box
from ._affine import from_interval as affine_from_interval
from ._affine_rules import AFFINE_RULES as AFFINE_RULES
from ._affine_rules import affine_inclusion as affine_inclusion
from ._affine_rules import eval_jaxpr_affine as eval_jaxpr_affine
from ._bnb import CHUNK as CHUNK
from ._bnb import REFERENCE_SETS as REFERENCE_SETS
from ._bnb import BnBResult as BnBResult
from ._bnb import branch_and_bound as branch_and_bound
from ._constants import Bound as Bound
from ._constants import Constants as Constants
from ._constants import compute_constants as compute_constants
from ._constants import delta_min as delta_min
from ._constants import initial_radius as initial_radius
from ._interpreter import EXPECTED_FAILURES as EXPECTED_FAILURES
from ._interpreter import INCLUSION_RULES as INCLUSION_RULES
from ._interpreter import UnsupportedPrimitiveError as UnsupportedPrimitiveError
from ._interpreter import eval_closed_jaxpr_interval as eval_closed_jaxpr_interval
from ._interpreter import natural_inclusion as natural_inclusion
from ._interpreter import register as register
from ._interval_ops import Interval as Interval
from ._jaxpr import sub_jaxprs as sub_jaxprs
from ._lipschitz import LipschitzBracket as LipschitzBracket
from ._lipschitz import lipschitz_bracket as lipschitz_bracket
from ._lipschitz import pair_search as pair_search
from ._lipschitz_verdict import DEFAULT_BUDGET_S as DEFAULT_BUDGET_S
from ._lipschitz_verdict import ROUNDING_RTOL as ROUNDING_RTOL
from ._lipschitz_verdict import check_lipschitz_claim as check_lipschitz_claim
from ._lipschitz_verdict import find_counterexample as find_counterexample
from ._lipschitz_verdict import lipschitz_claim_verdict as lipschitz_claim_verdict
from ._lipschitz_verdict import lipschitz_verdict as lipschitz_verdict
from ._lipschitz_verdict import replay_counterexample as replay_counterexample
from ._lipschitz_verdict import within_rounding as within_rounding
from ._ltable import CertifiedLTable as CertifiedLTable
from ._ltable import certified_lipschitz_table as certified_lipschitz_table
from ._reference import mode_hull as mode_hull
from ._reference import reference_rates as reference_rates
from ._reference import reference_state_cells as reference_state_cells
from ._reference import sampled_modes as sampled_modes
from ._reference import switch_brackets as switch_brackets
from ._reference import switches_in as switches_in
from ._refset import ReferenceSet as ReferenceSet
from ._report import bounds_report as bounds_report
from ._report import reference_set_from as reference_set_from
from ._sets import CoveredSet as CoveredSet
from ._sets import certified_d as certified_d
from ._sets import covered_set as covered_set
from ._sets import scalar_inclusion as scalar_inclusion
from ._sets import xt_half_widths as xt_half_widths
from ._theorems import decrease_check as decrease_check
from ._theorems import smallest_admissible_r as smallest_admissible_r
from ._theorems import theorem1_T as theorem1_T
from ._theorems import theorem2_T as theorem2_T
from ._theorems import theorem3_T as theorem3_T

__all__ = [
    "Affine",
    "affine_from_box",
    "affine_from_interval",
    "AFFINE_RULES",
    "eval_jaxpr_affine",
    "eval_closed_jaxpr_interval",
    "sampled_modes",
    "sub_jaxprs",
    "affine_inclusion",
    "BnBResult",
    "Bound",
    "bounds_report",
    "branch_and_bound",
    "certified_d",
    "certified_lipschitz_table",
    "CertifiedLTable",
    "check_lipschitz_claim",
    "CHUNK",
    "compute_constants",
    "Constants",
    "covered_set",
    "CoveredSet",
    "decrease_check",
    "DEFAULT_BUDGET_S",
    "delta_min",
    "EXPECTED_FAILURES",
    "find_counterexample",
    "INCLUSION_RULES",
    "initial_radius",
    "Interval",
    "interval",
    "lipschitz_bracket",
    "lipschitz_claim_verdict",
    "lipschitz_verdict",
    "LipschitzBracket",
    "mode_hull",
    "natural_inclusion",
    "pair_search",
    "reference_rates",
    "reference_set_from",
    "REFERENCE_SETS",
    "reference_state_cells",
    "ReferenceSet",
    "register",
    "replay_counterexample",
    "ROUNDING_RTOL",
    "scalar_inclusion",
    "smallest_admissible_r",
    "switch_brackets",
    "switches_in",
    "theorem1_T",
    "theorem2_T",
    "theorem3_T",
    "UnsupportedPrimitiveError",
    "within_rounding",
    "xt_half_widths",
]
