"""The benchmark's case and goals: the paper bogie and bridge, PID, 300 km/h, 4 modes, dt = 1e-4 s."""

from __future__ import annotations

SPEED = 300 / 3.6
DT = 1e-4
STEPS = 15_000
N_MODES = 4
GOALS = {
    "rollout_over_floor": ("single rollout / compiled scalar floor", "<=", 1.5),
    "grad_over_forward": ("value_and_grad (forward mode, 3 gains: the tuner's) / forward", "<=", 2.5),
    "hardware_over_ideal": ("rollout with the default sensors and every actuator limit / exact kinematics and "
                            "ideal actuator, per step", "<=", 1.3),
    "sweep_over_floor": ("sweep per speed-step (143 speeds) / compiled floor per step", "<=", 0.5),
    "scipy_over_rollout": ("scipy RK45 (matched accuracy) / single rollout", ">=", 50.0),
    "modes_exponent": ("cost per step against n_modes (log–log fit over the measured range)", "<=", 1.0),
    "grad_memory_1e6_gb": ("value_and_grad memory at 10⁶ steps, forward mode [GB]", "<=", 2.0),
    "tuner_memory_growth": ("the tuner's compiled memory at 10⁶ steps / at 10⁵ (forward mode, 3 gains)", "<=", 2.0),
    "compile_simulate_s": ("cold compile of simulate, paper case [s] (a fresh process, no cache)", "<=", 2.0),
    "compile_train_sweep_s": ("cold compile of a sweep of the 8-car train [s]", "<=", 10.0),
    "train_over_floor": ("8-car train: simulate per step / the numba floor of the same equations", "<=", 2.0),
    "computed_modes_train": ("8-car train: per step on computed modes (FE) / on the closed-form ones, same modes",
                             "<=", 1.2),
    "hslm_envelope_s": ("HSLM-A1…A10 × 65 speeds, 20 m span, 3 modes, moving forces, warm [s]", "<=", 3.0),
}
