"""What a tuning run writes: JSON (gains, settings, metrics, history) and figures in the project style."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import vbi_jax as vj
from tuning.gains import UNITS as GAIN_UNITS
from vbi_jax import io

from .. import plots
from ..plots import plt


def convergence_figure(result, title: str | None = None):
    """Cost against cost-and-gradient evaluations (log scale), accepted iterates marked."""
    h = result.history
    with plots.style():
        fig, ax = plt.subplots(figsize=(6.0, 3.4))
        ax.semilogy(h["evaluations"], h["cost"], marker=".", color=plots.colour("pid"))
        ax.set_xlabel("cost-and-gradient evaluations (rollouts per entry)")
        s = result.settings
        ax.set_ylabel(f"cost [{s.objective.units}]")
        ax.set_title(title or f"{s.optimizer.method}: {s.objective.describe()} "
                              f"({result.status}, {result.evaluations} evaluations)")
        fig.tight_layout()
    return fig


def body_figure(before, after, title: str):
    """Body acceleration and actuator forces before and after tuning (two Trajectories)."""
    panels = ("body_acc", "force_1", "force_2")
    with plots.style():
        fig, axes = plt.subplots(len(panels), 1, figsize=(7.0, 7.0), sharex=True)
        for tr, name, colour in ((before, "start gains", "#7f7f7f"), (after, "tuned gains", plots.colour("pid"))):
            for ax, panel in zip(axes, panels):
                ax.plot(np.asarray(tr.t), plots.PANELS[panel][1](tr), color=colour, label=name, lw=0.9)
        for ax, panel in zip(axes, panels):
            ax.set_ylabel(plots.PANELS[panel][0])
        axes[-1].set_xlabel("time t [s]")
        axes[0].legend(loc="upper right")
        axes[0].set_title(title)
        fig.align_ylabels(axes)
        fig.tight_layout()
    return fig


def sweep_figure(kmh, curves: dict, title: str):
    """RMS body acceleration and peak actuator force against speed for several gain sets
    (``curves``: label → (SweepResult, colour))."""
    with plots.style():
        fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.6), sharex=True)
        for name, (res, colour) in curves.items():
            axes[0].plot(kmh, np.asarray(res.rms_body_acc), color=colour, label=name)
            axes[1].plot(kmh, np.asarray(res.max_force).max(axis=1), color=colour, label=name)
        axes[0].set_ylabel("RMS body acceleration [m/s²]")
        axes[1].set_ylabel("peak actuator force [N]")
        axes[1].set_xlabel("speed v [km/h]")
        axes[0].legend(loc="upper left")
        axes[0].set_title(title)
        fig.align_ylabels(axes)
        fig.tight_layout()
    return fig


def pareto_figure(front, points: dict | None = None, title: str | None = None):
    """RMS body acceleration against peak actuator force along the tuned front, with reference
    points (``points``: label → (peak force [N], RMS acceleration [m/s²], colour))."""
    with plots.style():
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        ax.plot(front.max_force, front.rms_body_acc, marker="o", color=plots.colour("pid"),
                label="tuned PID (one point per force limit)")
        labels: dict = {}  # members whose optimum does not use their whole limit can coincide: one label
        for lim, f, a in zip(front.force_limits, front.max_force, front.rms_body_acc):
            key = next((k for k in labels if np.isclose(k[0], f, rtol=1e-3) and np.isclose(k[1], a, rtol=1e-3)), (f, a))
            labels.setdefault(key, []).append(f"{lim:g}")
        for (f, a), lims in labels.items():
            ax.annotate(", ".join(lims) + " N", (f, a), textcoords="offset points", xytext=(4, 4), fontsize=7)
        for name, (f, a, colour) in (points or {}).items():
            ax.plot([f], [a], marker="s", ls="none", color=colour, label=name)
        ax.set_yscale("log")
        ax.set_xlabel("peak actuator force max|U| [N]")
        ax.set_ylabel("RMS body acceleration [m/s²]")
        ax.set_title(title or "Comfort against actuator force")
        ax.legend(loc="upper right")
        fig.tight_layout()
    return fig


def gains_text(controller, names) -> str:
    parts = []
    for n in names:
        v = np.asarray(getattr(controller, n))
        parts.append(f"{n} = " + (f"{float(v):.4g}" if v.ndim == 0 else "[" + ", ".join(f"{x:.4g}" for x in v) + "]")
                     + f" {GAIN_UNITS[n]}")
    return ", ".join(parts)


def write_tune(result, out, vehicle, bridge, *, reference=None, label: str = "tuned",
               extra: dict | None = None) -> list[Path]:
    """Write :func:`tune_set` to ``out``, whole (:class:`vbi_jax.io.Staged`); returns the paths."""
    return tune_set(result, out, vehicle, bridge, reference=reference, label=label, extra=extra).commit()


def tune_set(result, out, vehicle, bridge, *, reference=None, label: str = "tuned",
             extra: dict | None = None) -> io.Staged:
    """``tune.json``, ``convergence.png``, ``body_acc.png`` (at the first speed) and, for several
    speeds, ``sweep.csv``/``sweep.png`` (start, tuned and ``reference`` gains against speed), staged
    for ``out``."""
    files = io.Staged(out)
    settings = result.settings
    s = settings.to_json()
    speed = s["speeds_m_s"][0]
    run = settings.run.replace(window="record")  # the figures and the first speed's summary: the whole record
    before, after = (vj.simulate(vehicle, bridge, c, speed=speed, run=run) for c in (result.start, result.controller))
    payload = result.to_json()
    payload["at_first_speed"] = {"start": vj.summary(before), "tuned": vj.summary(after)}
    if extra:
        payload.update(extra)
    payload["provenance"] = io.provenance(**{k: s[k] for k in ("objective", "force_limit_N", "tau_s", "period_s",
                                                                "optimizer", "dt_s", "n_modes")})
    files.json("tune.json", payload)
    files.figure(convergence_figure(result), "convergence.png")
    files.figure(body_figure(before, after, f"{type(result.controller).__name__} at {speed * 3.6:g} km/h: start vs "
                             "tuned gains"), "body_acc.png")
    if len(s["speeds_m_s"]) > 1:
        speeds = np.asarray(s["speeds_m_s"])
        kmh = speeds * 3.6
        kw = dict(run=run)
        curves = {"start gains": (vj.sweep(vehicle, bridge, result.start, speeds, **kw), "#7f7f7f"),
                  label: (vj.sweep(vehicle, bridge, result.controller, speeds, **kw), plots.colour("pid"))}
        if reference is not None:
            curves["reference"] = (vj.sweep(vehicle, bridge, reference, speeds, **kw), plots.colour("smc"))
        header = ["speed_kmh"] + [f"{n.replace(' ', '_')}_{q}" for n in curves for q in ("rms_body_acc_m_s2", "max_force_N")]
        cols = [kmh] + [a for res, _ in curves.values() for a in (np.asarray(res.rms_body_acc),
                                                                  np.asarray(res.max_force).max(axis=1))]
        files.csv("sweep.csv", header, np.column_stack(cols).tolist())
        files.figure(sweep_figure(kmh, curves, f"{label} over {len(speeds)} speeds"), "sweep.png")
    plt.close("all")
    return files
