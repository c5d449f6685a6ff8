"""One error policy: every public entry point, fed a wrong shape, a non-finite value or a bad
option, raises a DobsymError subclass whose message names the argument (dobsym.errors)."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import ESO, DisturbedModel

NAN = float("nan")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A scalar plant x' = x + u + w (Sec. 4.4) with its r = 0 DOBC, ESO, controllers."""
    model = DisturbedModel([[1.0]], [[1.0]], [[1.0]])
    delayed = model.replace(delay=0.2)
    design = dobsym.dobc(model, 1.0, 1.0, r=0)
    eso = ESO(model, 0)
    L = eso.bandwidth(20.0)
    ctrl = dobsym.controller(design, eso, L, Ts=0.01)
    deso = ESO(delayed, 0)
    pred = dobsym.dobp(delayed, 0.2, r=0)
    pctrl = dobsym.predictor_controller(pred, deso, deso.bandwidth(5.0), design.Kx, Ts=0.05)
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    plant = ca.Function("f", [x, u], [x + u])
    loop = dobsym.coupled_loop(model, design.Kx, design.Kw[0], eso, L)
    bounds = dobsym.CouplingBounds(beta_w=3.0, beta_wdot=1.0, beta_dx=2.0, beta_dw=1.0)
    trace = dobsym.record_trace(ctrl, 10)
    return {"model": model, "delayed": delayed, "design": design, "eso": eso, "L": L,
            "ctrl": ctrl, "pred": pred, "pctrl": pctrl, "deso": deso, "plant": plant,
            "loop": loop, "bounds": bounds, "trace": trace,
            "tmp": tmp_path_factory.mktemp("errors")}


def _scalar_f() -> ca.Function:
    x, u, w = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("w")
    return ca.Function("f", [x, u, w], [x + u + w])


def _w(t):
    return np.array([np.sin(t)])


# (entry point, case) -> (call, argument named in the message)
CASES: dict[str, tuple[Callable[[dict], object], str]] = {
    # model layer
    "DisturbedModel shape": (lambda e: DisturbedModel([[1.0]], [[1.0], [2.0]], [[1.0]]), "Bu"),
    "DisturbedModel nan": (lambda e: DisturbedModel([[NAN]], [[1.0]], [[1.0]]), "A"),
    "DisturbedModel delay": (lambda e: DisturbedModel([[1.0]], [[1.0]], [[1.0]], delay=-1),
                             "delay"),
    "linearize shape": (lambda e: dobsym.linearize(_scalar_f(), [0.0, 1.0], [0.0], [0.0]),
                        "x"),
    "linearize kind": (lambda e: dobsym.linearize(lambda x, u, w: {}[x], [0.0], [0.0], [0.0]),
                       "f"),
    "linearize nan": (lambda e: dobsym.linearize(
        lambda x, u, w: x + u + w, [NAN], [0.0], [0.0], nw=1), "x0"),
    "linearize option": (lambda e: dobsym.linearize(
        lambda x, u, w: x + u + w, [0.0], [0.0], [0.0], nw=1, tol=-1.0), "tol"),
    "NonlinearPlant shape": (lambda e: dobsym.NonlinearPlant(e["plant"], x_op=[0.0, 1.0]),
                             "x_op"),
    "NonlinearPlant nan": (lambda e: dobsym.NonlinearPlant(e["plant"], u_op=[NAN]), "u_op"),
    "NonlinearPlant option": (lambda e: dobsym.NonlinearPlant(e["plant"], delay=-1.0),
                              "delay"),
    "NonlinearPlant kind": (lambda e: dobsym.NonlinearPlant("x + u"), "rhs"),
    # design layer
    "dobc shape": (lambda e: dobsym.dobc(e["model"], 1.0, np.eye(2)), "R"),
    "dobc nan": (lambda e: dobsym.dobc(e["model"], NAN, 1.0), "gamma"),
    "dobc option": (lambda e: dobsym.dobc(e["model"], 1.0, 1.0, r=-1), "r"),
    "dobc kind": (lambda e: dobsym.dobc("model", 1.0), "model"),
    "dobc reference": (lambda e: dobsym.dobc(e["model"], 1.0, reference=np.eye(2)),
                       "reference"),
    "dobc reference kind": (lambda e: dobsym.dobc(e["model"], 1.0, reference="all"),
                            "reference"),
    "DOBC.u rho_r": (lambda e: dobsym.dobc(e["model"], 1.0, reference=True).u(
        [0.0], [0.0], [1.0, 2.0]), "rho_r"),
    "reference_filter nan": (lambda e: dobsym.reference_filter(1, NAN, 0.01), "bandwidth"),
    "reference_filter option": (lambda e: dobsym.reference_filter(-1, 1.0, 0.01), "order"),
    "ReferenceFilter.run shape": (lambda e: dobsym.reference_filter(1, 1.0, 0.01).run(
        np.zeros((3, 2))), "samples"),
    "rejection_gain shape": (lambda e: dobsym.rejection_gain(e["model"], [[1.0, 2.0]],
                                                             [[1.0]]), "Kx"),
    "rejection_gain nan": (lambda e: dobsym.rejection_gain(e["model"], [[1.0]], [[NAN]]),
                           "Theta"),
    "ESO option": (lambda e: ESO(e["model"], "two"), "r"),
    "ESO kind": (lambda e: ESO("model", 0), "model"),
    "place shape": (lambda e: e["eso"].place([-1.0]), "poles"),
    "place nan": (lambda e: e["eso"].place([-1.0, NAN]), "poles"),
    "place option": (lambda e: e["eso"].place([-1.0, -2.0], structure="diagonal"),
                     "structure"),
    "bandwidth nan": (lambda e: e["eso"].bandwidth(NAN), "omega_o"),
    "discretize shape": (lambda e: e["eso"].discretize(np.ones((3, 1)), 0.01), "L"),
    "discretize nan": (lambda e: e["eso"].discretize(e["L"], float("inf")), "Ts"),
    "discretize option": (lambda e: e["eso"].discretize(e["L"], 0.01, method="tustin"),
                          "method"),
    "lmi_observer_gain shape": (lambda e: dobsym.lmi_observer_gain(
        e["eso"], np.ones((1, 3)), dobsym.Disk(0.0, 40.0)), "K"),
    "lmi_observer_gain nan": (lambda e: dobsym.lmi_observer_gain(
        e["eso"], [[NAN, 1.0]], dobsym.Disk(0.0, 40.0)), "K"),
    "lmi_observer_gain option": (lambda e: dobsym.lmi_observer_gain(
        e["eso"], [[1.0, 1.0]], dobsym.Disk(0.0, 40.0), delta=-1.0), "delta"),
    "Disk nan": (lambda e: dobsym.Disk(0.0, NAN), "radius"),
    "dobp nan": (lambda e: dobsym.dobp(e["delayed"], NAN, r=0), "horizon"),
    "dobp option": (lambda e: dobsym.dobp(e["delayed"], 0.2, r=-1), "r"),
    "lechappe_predictor nan": (lambda e: dobsym.lechappe_predictor(e["delayed"], NAN),
                               "horizon"),
    "sanz_predictor option": (lambda e: dobsym.sanz_predictor(e["delayed"], 0.2, r=0,
                                                              intervals=0), "intervals"),
    "DOBP.predict shape": (lambda e: e["pred"].predict([0.0, 1.0], [0.0],
                                                       dobsym.ControlHistory.sampled(
                                                           [[0.0]] * 10, 0.05, t0=-0.5),
                                                       0.0), "x_hat"),
    "preview_control shape": (lambda e: dobsym.preview_control(e["design"], [1.0, 2.0], _w),
                              "x"),
    "preview_control nan": (lambda e: dobsym.preview_control(e["design"], [NAN], _w), "x"),
    "preview_control option": (lambda e: dobsym.preview_control(e["design"], [1.0], _w,
                                                                horizon=-1.0), "horizon"),
    "solve_preview_ocp shape": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [1.0, 2.0], _w, T=1.0, N=10), "x0"),
    "solve_preview_ocp nan": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [NAN], _w, T=1.0, N=10), "x0"),
    "solve_preview_ocp option": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [1.0], _w, T=1.0, N=10, method="euler"), "method"),
    "solve_preview_ocp ipopt": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [1.0], _w, T=1.0, N=10, ipopt_options={"tol": 1e-9}),
        "ipopt_options"),
    "solve_preview_ocp reference": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [1.0], _w, T=1.0, N=10, reference=lambda t: [1.0, 2.0]),
        "reference"),
    "solve_preview_ocp reference_selection": (lambda e: dobsym.solve_preview_ocp(
        e["model"], 1.0, 1.0, [1.0], _w, T=1.0, N=10, reference=_w,
        reference_selection=np.ones((2, 1))), "reference_selection"),
    "backward_sweep shape": (lambda e: dobsym.backward_sweep(e["model"], 1.0, np.eye(2), _w,
                                                             T=1.0), "R"),
    "backward_sweep nan": (lambda e: dobsym.backward_sweep(e["model"], 1.0, 1.0, _w, T=NAN),
                           "T"),
    "backward_sweep option": (lambda e: dobsym.backward_sweep(e["model"], 1.0, 1.0, _w, T=1.0,
                                                              terminal="free"), "terminal"),
    "closed_loop_cost shape": (lambda e: dobsym.closed_loop_cost(
        e["model"], lambda t, x: [0.0], [1.0, 2.0], _w, gamma=1.0, T=1.0), "x0"),
    "closed_loop_cost nan": (lambda e: dobsym.closed_loop_cost(
        e["model"], lambda t, x: [0.0], [1.0], _w, gamma=NAN, T=1.0), "gamma"),
    "closed_loop_cost option": (lambda e: dobsym.closed_loop_cost(
        e["model"], lambda t, x: [0.0], [1.0], _w, gamma=1.0, T=1.0, terminal="free"),
        "terminal"),
    "coupled_loop shape": (lambda e: dobsym.coupled_loop(e["model"], [[1.0, 2.0]], [[1.0]],
                                                         e["eso"], e["L"]), "Kx"),
    "coupled_loop nan": (lambda e: dobsym.coupled_loop(e["model"], [[NAN]], [[1.0]],
                                                       e["eso"], e["L"]), "Kx"),
    "CouplingBounds nan": (lambda e: dobsym.CouplingBounds(NAN, 1.0, 1.0, 1.0), "beta_w"),
    "stability_certificate nan": (lambda e: dobsym.stability_certificate(
        e["loop"], e["bounds"], rho=NAN), "rho"),
    "stability_certificate option": (lambda e: dobsym.stability_certificate(
        e["loop"], e["bounds"], rho=1.0, margin=-1.0), "margin"),
    "max_coupling option": (lambda e: dobsym.max_coupling(
        e["loop"], lambda b: e["bounds"], rho=1.0, bracket=(2.0, 1.0)), "bracket"),
    # controller layer
    "controller shape": (lambda e: dobsym.controller(e["design"], e["eso"], np.ones((3, 1))),
                         "L"),
    "controller nan": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"], Ts=NAN),
                       "Ts"),
    "controller option": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"], Ts=0.01,
                                                      method="tustin"), "method"),
    "controller limits": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"],
                                                      u_min=[NAN]), "u_min"),
    "predictor_controller shape": (lambda e: dobsym.predictor_controller(
        e["pred"], e["deso"], e["deso"].bandwidth(5.0), np.ones((1, 3)), Ts=0.05), "K"),
    "predictor_controller nan": (lambda e: dobsym.predictor_controller(
        e["pred"], e["deso"], e["deso"].bandwidth(5.0), [[1.0]], Ts=NAN), "Ts"),
    "predictor_controller option": (lambda e: dobsym.predictor_controller(
        e["pred"], e["deso"], e["deso"].bandwidth(5.0), [[1.0]], Ts=0.05, method="tustin"),
        "method"),
    "initial_state shape": (lambda e: e["ctrl"].initial_state([0.0]), "eta_hat0"),
    "initial_state nan": (lambda e: e["pctrl"].initial_state(u_prev=[NAN]), "u_prev"),
    "controller rate_limit": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"],
                                                          Ts=0.01, rate_limit=-1.0),
                              "rate_limit"),
    "controller reference": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"],
                                                         Ts=0.01, reference="derivatives"),
                             "reference"),
    "controller x_op": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"], Ts=0.01,
                                                    x_op=[1.0, 2.0]), "x_op"),
    "controller u_op": (lambda e: dobsym.controller(e["design"], e["eso"], e["L"], Ts=0.01,
                                                    u_op=[NAN]), "u_op"),
    "rest_state nan": (lambda e: e["ctrl"].rest_state([NAN], [0.0]), "y"),
    "runtime step nan": (lambda e: e["ctrl"].runtime().step([NAN]), "y"),
    "runtime step ref": (lambda e: e["ctrl"].runtime().step([0.0], [1.0]), "ref"),
    "runtime reset": (lambda e: e["ctrl"].runtime().reset(at_rest=[0.0]), "at_rest"),
    # engine layer
    "simulate shape": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                 x0=[1.0, 2.0]), "x0"),
    "simulate nan": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=NAN), "t_final"),
    "simulate reference": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                     reference=1.0), "reference"),
    "record_trace reference": (lambda e: dobsym.record_trace(e["ctrl"], 10, reference=1.0),
                               "reference"),
    "simulate option": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                  integrator="euler"), "integrator"),
    "simulate limits": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                  actuator_min=[NAN]), "actuator_min"),
    "simulate kind": (lambda e: dobsym.simulate(e["plant"], "pid", t_final=0.1),
                      "controller"),
    "simulate noise kind": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                      noise="white"), "noise"),
    "simulate noise count": (lambda e: dobsym.simulate(
        e["plant"], e["ctrl"], t_final=0.1, noise=[dobsym.noise.White(0.1)] * 2), "noise"),
    "simulate noise short": (lambda e: dobsym.simulate(
        e["plant"], e["ctrl"], t_final=0.1, noise=dobsym.noise.Sequence(np.zeros(5))), "noise"),
    "simulate process_noise": (lambda e: dobsym.simulate(
        e["plant"], e["ctrl"], t_final=0.1, process_noise=dobsym.noise.White(0.1)),
        "process_noise"),
    "simulate params unknown": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                          params={"mass": 2.0}), "params"),
    "simulate params kind": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                       params=[2.0]), "params"),
    "campaign option": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                  engine="gpu"), "engine"),
    "campaign chunk": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1, chunk=0),
                       "chunk"),
    "campaign nan": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=NAN), "t_final"),
    "campaign shape": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                 x0=[1.0, 2.0]), "x0"),
    "campaign params kind": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                       params={"a": 1.0}), "params"),
    "campaign count": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                 params=[None] * 2, scenarios=[{}] * 3),
                       "scenarios"),
    "campaign scenario keyword": (lambda e: dobsym.campaign(
        e["plant"], e["ctrl"], t_final=0.1, scenarios=[{"t_final": 1.0}]), "scenarios"),
    "campaign keep_traces": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                       keep_traces=[3]), "keep_traces"),
    "campaign client": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                  engine="dask", client="localhost"), "client"),
    "campaign cache_dir": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                     cache_dir=3), "cache_dir"),
    "campaign metrics": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                   metrics=3), "metrics"),
    "campaign keyword": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                   steps=3), "steps"),
    "campaign fan signal": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                      fan="w"), "fan"),
    "campaign fan index": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                     fan=("x", 99)), "fan"),
    "campaign fan kind": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                    fan=3), "fan"),
    "campaign fan_points": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                      fan="z", fan_points=1), "fan_points"),
    "campaign progress": (lambda e: dobsym.campaign(e["plant"], e["ctrl"], t_final=0.1,
                                                    progress="yes"), "progress"),
    "White std": (lambda e: dobsym.noise.White(-1.0), "std"),
    "White seed": (lambda e: dobsym.noise.White(1.0, seed=1.5), "seed"),
    "AR1 corr": (lambda e: dobsym.noise.AR1(1.0, 1.0), "corr"),
    "Sequence samples": (lambda e: dobsym.noise.Sequence([[NAN]]), "samples"),
    "Quantized step": (lambda e: dobsym.noise.Quantized(0.0), "step"),
    "NonlinearPlant params": (lambda e: dobsym.NonlinearPlant(e["plant"], params={"a": 1.0}),
                              "params"),
    "NonlinearPlant params value": (lambda e: dobsym.NonlinearPlant(
        _scalar_f(), params={"a": NAN}), "params"),
    "IntegratorOptions option": (lambda e: dobsym.IntegratorOptions(substeps=0), "substeps"),
    "IntegratorOptions method": (lambda e: dobsym.IntegratorOptions(method="euler"),
                                 "integrator"),
    "IntegratorOptions compile": (lambda e: dobsym.IntegratorOptions(compile=True), "compile"),
    "simulate substeps": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                    substeps=0), "substeps"),
    "simulate compile auto": (lambda e: dobsym.simulate(e["plant"], e["ctrl"], t_final=0.1,
                                                        compile="gcc"), "compile"),
    "generate_c option": (lambda e: dobsym.generate_c(e["ctrl"], e["tmp"] / "a",
                                                      precision="half"), "precision"),
    "generate_c name": (lambda e: dobsym.generate_c(e["ctrl"], e["tmp"] / "b", name="1x"),
                        "name"),
    "generate_c kind": (lambda e: dobsym.generate_c(object(), e["tmp"] / "c"), "controller"),
    "record_trace shape": (lambda e: dobsym.record_trace(e["ctrl"], 10, x0=[1.0, 2.0]), "x0"),
    "record_trace nan": (lambda e: dobsym.record_trace(e["ctrl"], 10, x0=[NAN]), "x0"),
    "record_trace option": (lambda e: dobsym.record_trace(e["ctrl"], -1), "steps"),
    "roundoff_bound option": (lambda e: dobsym.roundoff_bound(e["ctrl"], e["trace"], "half"),
                              "precision"),
    "roundoff_bound kind": (lambda e: dobsym.roundoff_bound(e["ctrl"], "trace", "double"),
                            "trace"),
    "verify_c option": (lambda e: dobsym.verify_c(e["ctrl"], e["tmp"] / "d", steps=-1),
                        "steps"),
    "from_statespace index": (lambda e: dobsym.from_statespace(
        dobsym.to_statespace(e["model"]), control_inputs=0, disturbance_inputs=1,
        measured_outputs=[5]), "measured_outputs"),
    "to_statespace delay": (lambda e: dobsym.to_statespace(e["delayed"]), "delay"),
    "plant_from_nlsys kind": (lambda e: dobsym.plant_from_nlsys(e["plant"]), "sys"),
    "NonlinearPlant.from_model kind": (lambda e: dobsym.NonlinearPlant.from_model(e["plant"]),
                                       "model"),
    "controller_statespace option": (lambda e: dobsym.controller_statespace(
        e["ctrl"], continuous=True), "continuous"),
    "controller_iosystem kind": (lambda e: dobsym.controller_iosystem("ctrl"), "controller"),
    "design_space observer": (lambda e: dobsym.design_space(
        e["model"], r=0, Ts=0.01, gamma=1.0, observer={"Q_w": [[1.0]]}), "observer"),
    "design_space tune": (lambda e: dobsym.design_space(
        e["model"], r=0, Ts=0.01, gamma=1.0, observer=e["L"].L, tune=("R",)), "tune"),
    "design_space nan": (lambda e: dobsym.design_space(
        e["model"], r=0, Ts=0.01, gamma=NAN, observer=e["L"].L), "gamma"),
    "tuning_problem kind": (lambda e: dobsym.tuning_problem(
        "space", e["plant"], [{}], dobsym.TuningObjective.cost(1.0), t_final=0.1), "space"),
    "tuning_problem scenarios": (lambda e: dobsym.tuning_problem(
        dobsym.design_space(e["model"], r=0, Ts=0.01, gamma=1.0, observer=e["L"].L),
        e["plant"], {"x0": 1.0}, dobsym.TuningObjective.cost(1.0), t_final=0.1), "scenarios"),
    "tune solver": (lambda e: dobsym.tune(
        dobsym.design_space(e["model"], r=0, Ts=0.01, gamma=1.0, observer=e["L"].L),
        e["plant"], [{}], dobsym.TuningObjective.cost(1.0), t_final=0.1, solver="adam"),
        "solver"),
    "tune max_radius": (lambda e: dobsym.tune(
        dobsym.design_space(e["model"], r=0, Ts=0.01, gamma=1.0, observer=e["L"].L),
        e["plant"], [{}], dobsym.TuningObjective.cost(1.0), t_final=0.1, max_radius=2.0),
        "max_radius"),
    # persistence
    "save kind": (lambda e: dobsym.save(object(), "x.json"), "save"),
    "save path": (lambda e: dobsym.save(dobsym.dobc(e["model"], 1.0), 7), "path"),
    "load path": (lambda e: dobsym.load(["x.json"]), "path"),
    "load missing": (lambda e: dobsym.load("/nonexistent/dobsym/design.json"), "path"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_a_dobsym_error_naming_the_argument(env, case):
    call, argument = CASES[case]
    with pytest.raises(dobsym.DobsymError) as info:
        call(env)
    message = str(info.value)
    assert argument in message, f"{case}: the message does not name {argument!r}: {message}"
    # and the builtin of its meaning, for `except ValueError/TypeError` in users' scripts
    assert isinstance(info.value, ValueError | TypeError | RuntimeError)


def test_every_error_class_is_a_dobsym_error():
    for name in ("ModelError", "OptionError", "ArgumentTypeError", "DesignError",
                 "SolverError", "CBuildError", "SimulationDiverged"):
        assert issubclass(getattr(dobsym, name), dobsym.DobsymError), name
    assert issubclass(dobsym.OptionError, ValueError)
    assert issubclass(dobsym.ArgumentTypeError, TypeError)
    assert issubclass(dobsym.ModelError, ValueError)


def test_every_public_function_is_covered():
    # each public function of the top level appears in at least one case above
    import inspect

    skip = {"closed_loop",  # the deprecated alias of coupled_loop
            "preview_control_trajectory", "preview_law",  # share preview_control's checks
            "certify_coupling", "check_solution", "instability_threshold",  # share the loop's
            "dobp_observer_gain",  # lmi_observer_gain with K = Psi
            "run_c"}  # needs a built package: tests/test_codegen.py::test_bad_inputs
    public = {n for n in dobsym.__all__ if inspect.isfunction(getattr(dobsym, n))}
    covered = {c.split()[0] for c in CASES}
    assert not (public - skip - covered), sorted(public - skip - covered)
