"""The simulation engine: sampled-data closed loops of a nonlinear CasADi plant with a
controller (3.17), integrated on the sample grid, with noise and parameter sets.
"""


# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._integrator import Outcome, check_outcome, choose_compiler, error_estimate, plan, run
from ._jitcache import JitResult, cache_dir, jit, jit_cached, resolve_compiler
from ._loop import (
    CHUNK_STEPS,
    Loop,
    LoopRun,
    LoopSpec,
    build_loop,
    dae_params,
    extra_symbols,
    input_rows,
    measured_output,
    mode_rate,
    run_loop,
    sampled_dae,
    segment,
)
from ._simulate import (
    IntegratorOptions,
    SimulationDiverged,
    SimulationResult,
    SimulationRun,
    collect_result,
    initial_loop_state,
    run_metrics,
    setup_run,
    simulate,
)

__all__ = [
    "CHUNK_STEPS",
    "IntegratorOptions",
    "JitResult",
    "Loop",
    "LoopRun",
    "LoopSpec",
    "Outcome",
    "SimulationDiverged",
    "SimulationResult",
    "SimulationRun",
    "build_loop",
    "cache_dir",
    "check_outcome",
    "choose_compiler",
    "collect_result",
    "dae_params",
    "error_estimate",
    "extra_symbols",
    "initial_loop_state",
    "input_rows",
    "jit",
    "jit_cached",
    "measured_output",
    "mode_rate",
    "plan",
    "resolve_compiler",
    "run",
    "run_loop",
    "run_metrics",
    "sampled_dae",
    "segment",
    "setup_run",
    "simulate",
]
