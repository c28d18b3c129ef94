"""Sweeps: a batch of initial states x phases simulated in chunks, the checks of the paper's
guarantees on them, the baselines, and the output folder (written, and read back by
:func:`load_sweep`).
"""

from ._baselines import periodic_baseline as periodic_baseline
from ._bounds import TheoremT as TheoremT
from ._bounds import certified_table as certified_table
from ._bounds import theorem_T as theorem_T
from ._checks import CHECK_NAMES as CHECK_NAMES
from ._checks import check_accumulation as check_accumulation
from ._checks import check_decrease as check_decrease
from ._checks import check_divergence as check_divergence
from ._checks import check_inter_event as check_inter_event
from ._checks import check_ultimate_bound as check_ultimate_bound
from ._checks import decrease_tolerance as decrease_tolerance
from ._checks import locators as locators
from ._checks import replay_command as replay_command
from ._ci import junit_xml as junit_xml
from ._ci import summary_markdown as summary_markdown
from ._cluster import EXIT_PEER_LOST as EXIT_PEER_LOST
from ._cluster import PEER_TIMEOUT_S as PEER_TIMEOUT_S
from ._cluster import BarrierTimeout as BarrierTimeout
from ._cluster import Cluster as Cluster
from ._cluster import PeerLost as PeerLost
from ._cluster import connect_cluster as connect_cluster
from ._config import L_POLICIES as L_POLICIES
from ._config import PHASE_SAMPLINGS as PHASE_SAMPLINGS
from ._config import X0_SAMPLINGS as X0_SAMPLINGS
from ._config import SweepConfig as SweepConfig
from ._config import config_from_dict as config_from_dict
from ._config import load_config as load_config
from ._config import resolve_problem as resolve_problem
from ._config import sample_initial_states as sample_initial_states
from ._config import with_default_reference as with_default_reference
from ._folder import SweepData as SweepData
from ._folder import initial_states as initial_states
from ._folder import load_sweep as load_sweep
from ._folder import sweep_region as sweep_region
from ._perturbation import DEFAULT_PIECES as DEFAULT_PIECES
from ._perturbation import add_perturbation_arguments as add_perturbation_arguments
from ._perturbation import add_search_arguments as add_search_arguments
from ._perturbation import parse_delay as parse_delay
from ._perturbation import parse_signal as parse_signal
from ._perturbation import perturbation_from_args as perturbation_from_args
from ._perturbation import perturbation_of as perturbation_of
from ._perturbation import search_space_of as search_space_of
from ._pipeline import BACKGROUND_PREFIX as BACKGROUND_PREFIX
from ._pipeline import Background as Background
from ._pipeline import SweepResult as SweepResult
from ._pipeline import run_sweep as run_sweep
from ._report import early_suffix as early_suffix
from ._report import report_markdown as report_markdown
from ._runner import ChunkLimitReached as ChunkLimitReached
from ._verify import verify as verify

__all__ = [
    "add_perturbation_arguments",
    "add_search_arguments",
    "DEFAULT_PIECES",
    "parse_delay",
    "parse_signal",
    "perturbation_from_args",
    "perturbation_of",
    "search_space_of",
    "BACKGROUND_PREFIX",
    "Background",
    "EXIT_PEER_LOST",
    "PEER_TIMEOUT_S",
    "early_suffix",
    "BarrierTimeout",
    "certified_table",
    "check_accumulation",
    "check_decrease",
    "check_divergence",
    "check_inter_event",
    "CHECK_NAMES",
    "check_ultimate_bound",
    "ChunkLimitReached",
    "Cluster",
    "config_from_dict",
    "connect_cluster",
    "decrease_tolerance",
    "initial_states",
    "L_POLICIES",
    "load_config",
    "load_sweep",
    "locators",
    "PeerLost",
    "periodic_baseline",
    "PHASE_SAMPLINGS",
    "replay_command",
    "report_markdown",
    "resolve_problem",
    "run_sweep",
    "sample_initial_states",
    "sweep_region",
    "SweepConfig",
    "SweepData",
    "SweepResult",
    "theorem_T",
    "TheoremT",
    "with_default_reference",
    "X0_SAMPLINGS",
    "junit_xml",
    "summary_markdown",
    "verify",
]
