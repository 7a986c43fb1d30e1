"""The committed results are what the code computes now: every simulated and swept number in `results/`
matches a fresh computation to 1e-9 relative (rounding: the in-loop reductions sum chunk by chunk, and the
comfort filters' 0.4 Hz high pass amplifies rounding to ~1e-10), the published tuned costs re-evaluate to
1e-9 at their gains, and a fresh tuning lands within 0.5 % of its committed cost (a flat optimum: the gains
themselves may drift between machines).  The quick tests take a few cases of each study; `-m slow` takes
every case and ensemble."""

import csv
import dataclasses
import json
import pathlib

import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning.measure import metrics_at
from tuning.tuner import prepare
from vbi_app.studies import control, paper, rough_track, train, tuning_cases
from vbi_jax import lqg

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"
REL = 1e-9
TUNED_REL = 5e-3


def load(path):
    return json.loads((RESULTS / path).read_text())


def rows(path):
    with open(RESULTS / path) as f:
        return list(csv.DictReader(f))


def close(fresh, committed, rel=REL, where=""):
    """Every number of ``committed`` (a JSON value) equals ``fresh``'s (same keys; missing keys in fresh fail)."""
    if isinstance(committed, dict):
        for k, v in committed.items():
            close(fresh[k], v, rel, f"{where}.{k}")
    elif isinstance(committed, list):
        assert len(fresh) == len(committed), where
        for i, (a, b) in enumerate(zip(fresh, committed)):
            close(a, b, rel, f"{where}[{i}]")
    elif isinstance(committed, (int, float)) and not isinstance(committed, bool):
        assert fresh == pytest.approx(committed, rel=rel, abs=1e-300), where
    else:
        assert fresh == committed, where


def test_the_paper_cases_are_current():
    committed = load("paper/summary.json")
    assert committed["provenance"]["parameters"]["dt"] == 1e-4
    fresh = {case: vj.summary(tr) for case, tr in paper.run_cases(dt=1e-4).items()}
    close(fresh, committed["summary"], where="summary")
    window = vj.crossing_window(vj.paper_bogie(), vj.paper_bridge(), paper.SPEED)
    close(paper.table3_rows(paper.run_cases(dt=1e-4), window), committed["table3"], where="table3")


def test_the_paper_sweep_is_current():
    table = rows("paper/sweep.csv")
    picked = [table[i] for i in (0, 20, 76, 142)]
    speeds = np.array([float(r["speed_kmh"]) for r in picked]) / 3.6
    for case, controller in paper.controllers().items():
        res = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), controller, speeds, progress=False)
        for i, row in enumerate(picked):
            for name, column in (("max_body_disp", "max_body_disp_m"), ("max_body_acc", "max_body_acc_m_s2"),
                                 ("max_midspan", "max_midspan_m")):
                assert float(getattr(res, name)[i]) == pytest.approx(float(row[f"{case}_{column}"]), rel=REL), (
                    case, name, row["speed_kmh"])
            assert float(res.max_force[i, 0]) == pytest.approx(float(row[f"{case}_max_force_1_N"]), rel=REL, abs=1e-12)


def _tuning_controllers():
    """Each committed case's start and tuned controllers, rebuilt from the study's definitions."""
    summary = load("tuning/summary.json")
    defined = {c.name: c for c in tuning_cases.cases(summary["paper_pid_max_force_N"])}
    out = {}
    for row in summary["cases"]:
        data = load(f"tuning/{row['case']}/tune.json")
        case = defined[row["case"]]
        start = case.controller or out["pid_paper_limit"][1]
        out[row["case"]] = (start, dataclasses.replace(start, **data["tuned_gains"]), case, data)
    return out


def _evaluate(case, start, controller):
    speeds = paper.SPEED if case.speeds_kmh is None else np.asarray(case.speeds_kmh) / 3.6
    prep = prepare(vj.paper_bogie(), vj.paper_bridge(), start, speeds=speeds, run=vj.Run(window=case.window))
    return metrics_at(prep, prep.space.coordinates(controller))


QUICK_CASES = ("pid_paper_limit", "pid_1kN_lag", "smc_1kN_model_error")


@pytest.mark.parametrize("name", QUICK_CASES)
def test_the_published_tuning_costs_re_evaluate(name):
    start, tuned, case, data = _tuning_controllers()[name]
    assert data["status"] in ("converged", "max_steps")
    for label, controller in (("before", start), ("after", tuned)):
        fresh = _evaluate(case, start, controller)
        close(fresh["cost"], data["metrics"][label]["cost"], where=f"{name}.{label}")
        close(fresh["mean"], data["metrics"][label]["mean"], rel=1e-8, where=f"{name}.{label}.mean")


def test_a_fresh_tuning_lands_on_the_published_cost():
    start, _, _, data = _tuning_controllers()["pid_1kN_lag"]
    r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), start, speeds=paper.SPEED)
    assert r.metrics["after"]["cost"] == pytest.approx(data["metrics"]["after"]["cost"], rel=TUNED_REL)


@pytest.mark.slow
def test_every_published_tuning_case_re_evaluates_and_re_tunes():
    for name, (start, tuned, case, data) in _tuning_controllers().items():
        fresh = _evaluate(case, start, tuned)
        close(fresh["cost"], data["metrics"]["after"]["cost"], where=name)
        speeds = paper.SPEED if case.speeds_kmh is None else np.asarray(case.speeds_kmh) / 3.6
        r = tuning.tune(vj.paper_bogie(), vj.paper_bridge(), start, speeds=speeds, run=vj.Run(window=case.window))
        assert r.metrics["after"]["cost"] == pytest.approx(data["metrics"]["after"]["cost"], rel=TUNED_REL), name


def _rough_controllers(summary):
    pid = vj.paper_pid(vj.Actuator(force_limit=rough_track.FORCE_LIMIT, tau=rough_track.TAU))
    ctrl = {"passive": vj.Passive(), "pid": vj.paper_pid(), "smc": vj.paper_smc()}
    for name, t in summary["tuning"].items():
        ctrl[name] = dataclasses.replace(pid, **t["gains"])
    return ctrl


def test_the_rough_track_smooth_figures_are_current():
    summary = load("rough_track/summary.json")
    assert summary["quick"] is False
    dt = summary["settings"]["dt_s"]
    for name, controller in _rough_controllers(summary).items():
        res = vj.sweep(vj.paper_bogie(), vj.paper_bridge(), controller, paper.SPEED, run=rough_track.rough_run(dt),
                       progress=False)
        fresh = {k: float(v[0]) for k, v in vj.montecarlo.samples_of(res).items()}
        close(fresh, summary["controllers"][name]["smooth"], where=name)


@pytest.mark.slow
def test_the_rough_track_ensembles_are_current():
    summary = load("rough_track/summary.json")
    s = summary["settings"]
    for name, controller in _rough_controllers(summary).items():
        ens = vj.montecarlo.rough_track(vj.paper_bogie(), vj.paper_bridge(), controller, paper.SPEED,
                                        n_samples=s["n_samples"], seed=s["seed"], run=rough_track.rough_run(s["dt_s"]),
                                        progress=False, **rough_track.SPECTRUM)
        close(ens.stats, summary["controllers"][name]["rough"], where=name)


@pytest.mark.parametrize("index", [20])
def test_the_train_study_is_current(index):
    summary = load("train/summary.json")
    assert summary["quick"] is False and summary["train"]["formation"] == train.FORMATION
    row = {k: float(v) for k, v in rows("train/speed.csv")[index].items()}
    bridge = vj.zeng2014_bridge(train.ZETA)
    v = row["speed_kmh"] / 3.6
    for name in ("passive", "primary", "secondary"):
        gains = None if name == "passive" else summary["tuning"][name]["gains"]
        res = train.sweep(train.FORMATION, name, train.controller(name, gains), bridge, [v], summary["dt_s"],
                          summary["tracks"]["n_components"])
        for column in train.FIELDS:
            fresh = train.figure_at(res, column, 0)
            assert fresh == pytest.approx(row[f"{name}_{column}"], rel=REL, abs=1e-300), (name, column)
        if name == "passive":
            assert float(res.max_deck_acc[0]) == pytest.approx(row["max_deck_acc_m_s2"], rel=REL)
            assert 1e3 * float(res.max_midspan[0]) == pytest.approx(row["max_midspan_mm"], rel=REL)


def test_the_control_study_is_current():
    # The tuned PID behind the sensors and the realistic actuator, re-evaluated on the training set from
    # its committed gains (12 rough-track crossings): every column of its table row.
    summary = load("control/summary.json")
    assert summary["quick"] is False
    train_set, _, entries = control.training_and_validation_sets(quick=False)
    pid = vj.PID(**summary["tuning"]["PID tuned"]["gains"], actuator=control.ACTUATOR, sensors=vj.Sensors())
    fresh = control.summarise(control.evaluate(pid, entries["training"], summary["settings"]["dt_s"]))
    close(fresh, summary["controllers"]["PID tuned"]["training"], where="PID tuned")


def test_the_control_studys_tuned_observer_feedback_is_current():
    # The LQG design with its committed tuned K, measured on both sets by the program its tuning reports with:
    # its table rows.  (Not by the sweep as the PID above: this K's high-gain loop through the sensors' quanta
    # moves its cost by ~2e-4 at a last-bit change of K, results/README.md, so another program's rounding is
    # another figure at that level.)
    summary = load("control/summary.json")
    dt = summary["settings"]["dt_s"]
    train_set, valid_set, _ = control.training_and_validation_sets(quick=False)
    design = lqg.lqg(vj.paper_bogie(), 300 / 3.6, control.ACTUATOR, vj.Sensors(), dt)
    tuned = dataclasses.replace(design, K=np.asarray(summary["tuning"]["LQG, K tuned"]["gains"]["K"]))
    fresh = control.measured(tuned, control.protocol(train_set, valid_set, dt, control.MAX_STEPS))
    close(fresh, summary["controllers"]["LQG, K tuned"], where="LQG, K tuned")


def test_the_hslm_check_is_current():
    from vbi_app.studies import hslm

    env = hslm.run(hslm.Check())
    table = rows("hslm/envelope.csv")
    assert len(table) == len(env.trains) * env.speeds.size
    for r in table:
        i, j = env.trains.index(r["train"]), int(np.argmin(np.abs(env.speeds * 3.6 - float(r["speed_kmh"]))))
        assert float(r["max_deck_acc_m_s2"]) == pytest.approx(env.acc[i, j], rel=REL)
        assert float(r["max_midspan_m"]) == pytest.approx(env.deflection[i, j], rel=REL)
    assert load("hslm/envelope.json")["governing"]["train"] == env.governing()[0]
