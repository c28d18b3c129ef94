"""Sweeps: a batch of initial states x phases simulated in chunks, the checks of the paper's
guarantees on them, the baselines, and the output folder.
"""

from etverify.sweep._baselines import periodic_baseline
from etverify.sweep._bounds import TheoremT, certified_table, theorem_T
from etverify.sweep._checks import (
    CHECK_NAMES,
    check_accumulation,
    check_decrease,
    check_divergence,
    check_inter_event,
    check_ultimate_bound,
    locators,
    replay_command,
)
from etverify.sweep._cluster import BarrierTimeout, Cluster, Session, connect_cluster
from etverify.sweep._config import (
    L_POLICIES,
    PHASE_SAMPLINGS,
    REQUIRED,
    X0_SAMPLINGS,
    SweepConfig,
    check_dims,
    config_from_dict,
    load_config,
    resolve_problem,
    sample_indices,
    sample_initial_states,
    validate,
)
from etverify.sweep._pipeline import SweepResult, run_sweep
from etverify.sweep._report import (
    FORMAT,
    build_summary,
    report_markdown,
    trajectory_table,
    write_outputs,
)
from etverify.sweep._runner import (
    BOUND_SOURCES,
    ENGINE_SOURCES,
    HIST_EDGES,
    ChunkLimitReached,
    Progress,
    Runner,
    code_hash,
    npz_bytes,
    read_json,
    reduce_rollout,
)
from etverify.sweep._stages import Baselines, Checks, SweepInputs, prepare

__all__ = [
    "BOUND_SOURCES",
    "BarrierTimeout",
    "Baselines",
    "CHECK_NAMES",
    "Checks",
    "ChunkLimitReached",
    "Cluster",
    "ENGINE_SOURCES",
    "FORMAT",
    "HIST_EDGES",
    "L_POLICIES",
    "PHASE_SAMPLINGS",
    "Progress",
    "REQUIRED",
    "Runner",
    "Session",
    "SweepConfig",
    "SweepInputs",
    "SweepResult",
    "TheoremT",
    "X0_SAMPLINGS",
    "build_summary",
    "certified_table",
    "check_accumulation",
    "check_decrease",
    "check_dims",
    "check_divergence",
    "check_inter_event",
    "check_ultimate_bound",
    "code_hash",
    "config_from_dict",
    "connect_cluster",
    "load_config",
    "locators",
    "npz_bytes",
    "periodic_baseline",
    "prepare",
    "read_json",
    "reduce_rollout",
    "replay_command",
    "report_markdown",
    "resolve_problem",
    "run_sweep",
    "sample_indices",
    "sample_initial_states",
    "theorem_T",
    "trajectory_table",
    "validate",
    "write_outputs",
]
