"""scaling.md, scaling.json and the SVG plots of a scaling experiment, with the model's check and predictions.

The plots are drawn by :mod:`hmcpso_dist.evaluation.figures`.
"""

from __future__ import annotations

import filecmp
import json
import math
import statistics
from pathlib import Path

from hmcpso_dist._util.atomic_files import atomic_write_text
from hmcpso_dist.scaling import model

#: What the scaling experiment is held to (docs/scaling.md, "Targets").
TARGET_MODEL_ERROR = 0.15
TARGET_STRONG_EFFICIENCY_2 = 0.80
TARGET_WEAK_EFFICIENCY_32 = 0.90



def efficiencies(points: list[dict]) -> dict[str, float]:
    """Measured efficiency of each point against the 1-worker point of its mode and delay (strong:
    ``T1 / (W TW)``, weak: ``T1 / TW``); points without such a baseline are left out."""
    base = {(p["mode"], p["delay_s"]): p["frame_s"] for p in points if p["workers"] == 1}
    out = {}
    for p in points:
        one = base.get((p["mode"], p["delay_s"]))
        if one is not None:
            ratio = one / p["frame_s"]
            out[p["name"]] = ratio / p["workers"] if p["mode"] == "strong" else ratio
    return out


def _fit_point(points: list[dict]) -> dict:
    ones = [p for p in points if p["mode"] == "strong" and p["workers"] == 1] or points
    return min(ones, key=lambda p: (p["delay_s"], p["workers"]))


def analyse(results: dict) -> dict:
    """Add the model (constants, per-point check, predictions), efficiencies and targets to ``results``."""
    points, settings = results["points"], results["settings"]
    iterations, stages, every, cores = settings["iterations"], results["stages"], settings["report_every"], \
        results["cores"]
    fitted = _fit_point(points)
    added = {k: max(0.0, v["added_s"]) for k, v in results["round_trips"].items()}  # noise can make 0 negative
    machine = model.fit(fitted, iterations, stages, every, cores, added[f"{fitted['delay_s']:g}"])
    check = model.check(machine, points, iterations, stages, every, cores, added)
    for row in check:
        row["fit"] = row["name"] == fitted["name"]
    errors = [abs(r["error"]) for r in check if not r["fit"]]
    down = statistics.median(b for p in points for b in p["bytes_down_per_worker_frame"])
    up_per_subswarm = statistics.median(sum(p["bytes_up_per_worker_frame"]) / p["subswarms"] for p in points)
    predicted = model.predictions(machine, iterations, down, up_per_subswarm)
    eff = efficiencies(points)
    weak32 = {r["spot_check"]: r["efficiency"] for r in predicted if r["mode"] == "weak" and r["workers"] == 32
              and r["rtt_s"] == 1e-4 and r["rate_bit_s"] == 1e10}
    strong2 = [eff[p["name"]] for p in points if p["mode"] == "strong" and p["workers"] == 2 and p["name"] in eff]
    accuracy = {p["subswarms"]: p["accuracy"]["mean_mm"] for p in points
                if p["mode"] == "weak" and p["accuracy"] and p["delay_s"] == min(q["delay_s"] for q in points)}
    results["model"] = {
        "constants": model.as_dict(machine), "fitted_on": fitted["name"], "check": check,
        "median_error": statistics.median(errors) if errors else math.nan,
        "bytes_down_per_worker_frame": down, "bytes_up_per_subswarm_frame": up_per_subswarm,
        "predictions": predicted,
    }
    results["efficiency"] = eff
    results["poses_identical"] = _same_poses(points)
    results["targets"] = {
        "model_median_error": results["model"]["median_error"],
        "strong_efficiency_2_workers": min(strong2) if strong2 else math.nan,
        # at hmcpso-master's default spot check (every report re-evaluated); by spot check beside it
        "predicted_weak_efficiency_32": weak32.get(model.PREDICTED_SPOT_CHECKS[0], math.nan),
        "predicted_weak_efficiency_32_by_spot_check": {f"{q:g}": e for q, e in weak32.items()},
        "accuracy_gain_2_to_8_subswarms_mm": (accuracy[2] - accuracy[8]) if {2, 8} <= set(accuracy) else math.nan,
    }
    return results


def _same_poses(points: list[dict]) -> bool | None:
    """Whether the points with the same swarms (strong: all; weak: one worker count) have byte-identical
    poses.csv whatever their workers and delays (they must: the same swarms and seed, docs/architecture.md,
    "Determinism"); None when no two points share their swarms."""
    groups: dict[int, list[str]] = {}
    for p in points:
        groups.setdefault(p["subswarms"] if p["mode"] == "weak" else -1, []).append(p["poses_csv"])
    pairs = [(g[0], other) for g in groups.values() for other in g[1:]]
    if not pairs:
        return None
    return all(filecmp.cmp(a, b, shallow=False) for a, b in pairs)


def _ms(seconds: float) -> str:
    return "-" if seconds is None or math.isnan(seconds) else f"{seconds * 1e3:.1f}"


def _pct(value: float) -> str:
    return "-" if value is None or math.isnan(value) else f"{value * 100:.0f} %"


def _svg(path: Path, series: dict[str, list[tuple[float, float]]], **labels) -> None:
    """A line plot of (x, y) points per series, a dot at each: the grids have a few points a line."""
    from hmcpso_dist.evaluation.figures import line_plot

    columns = {name: ([x for x, _ in points], [y for _, y in points]) for name, points in series.items()}
    line_plot(path, columns, size=(560, 340), markers=True, **labels)


def _plots(results: dict, out: Path) -> list[str]:
    points, eff = results["points"], results["efficiency"]
    names = []
    for mode in ("strong", "weak"):
        mine = [p for p in points if p["mode"] == mode]
        if not mine:
            continue
        delays = sorted({p["delay_s"] for p in mine})
        frame = {f"{d * 1e3:g} ms": [(p["workers"], p["frame_s"]) for p in mine if p["delay_s"] == d] for d in delays}
        effs = {f"{d * 1e3:g} ms": [(p["workers"], eff[p["name"]]) for p in mine
                                    if p["delay_s"] == d and p["name"] in eff] for d in delays}
        for stem, title, label, series in ((f"{mode}_frame_time", f"{mode} scaling: frame time", "s per frame", frame),
                                           (f"{mode}_efficiency", f"{mode} scaling: efficiency", "efficiency", effs)):
            _svg(out / f"{stem}.svg", series, title=title, xlabel="workers", ylabel=label)
            names.append(f"{stem}.svg")
    weak = [p for p in points if p["mode"] == "weak" and p["accuracy"]]
    if weak:
        delays = sorted({p["delay_s"] for p in weak})
        series = {f"{d * 1e3:g} ms": [(p["subswarms"], p["accuracy"]["mean_mm"]) for p in weak if p["delay_s"] == d]
                  for d in delays}
        _svg(out / "accuracy.svg", series, title="accuracy against sub-swarms (weak)", xlabel="sub-swarms",
             ylabel="mean error, mm (eq 15)")
        names.append("accuracy.svg")
    return names


def markdown(results: dict, plots: list[str]) -> str:
    """scaling.md's text: the setting, round trips, measured points, model, predictions and targets."""
    lines = (_setting_lines(results) + _round_trip_lines(results["round_trips"]) + _measured_lines(results, plots)
             + _model_lines(results["model"]) + _prediction_lines(results["model"])
             + _target_lines(results["targets"]))
    return "\n".join(lines)


def _setting_lines(results: dict) -> list[str]:
    """The title, what was run on what, and how the network was made."""
    s, net = results["settings"], results["network"]
    lines = ["# Scaling", "",
             f"Capture `{results['capture']}`, frames {results['frames'][0]}:{results['frames'][1]}, "
             f"{s['iterations']} iterations a stage, {results['stages']} stages, report every {s['report_every']}, "
             f"seed {s['seed']}; {results['cores']} cores. Frame figures are medians over the frames after frame 0 "
             f"(its initialisation is apart). How to read this page: docs/scaling.md.", ""]
    if net["namespaces"]:
        lines.append("Network: each worker in its own network namespace, joined by a veth pair"
                     + (f" with a tbf rate limit of {s['rate_bit_s'] / 1e9:g} Gbit/s" if s["rate_bit_s"] else "")
                     + "; the delay is added by the relay (no netem on this kernel).")
    else:
        lines.append(f"**Network: {net['fallback']}.** (Not across namespaces.)")
    return lines


def _round_trip_lines(round_trips: dict) -> list[str]:
    """The "Round trips" section: requested, measured, undelayed and added round trip per delay."""
    lines = ["", "## Round trips", "", "| requested ms | measured ms | undelayed ms | added ms |",
             "| --- | --- | --- | --- |"]
    for key, rt in round_trips.items():
        lines.append(f"| {float(key) * 1e3:g} | {_ms(rt['median_s'])} | {_ms(rt['base_median_s'])} | "
                     f"{rt['added_s'] * 1e3:.3f} |")
    return lines


def _measured_lines(results: dict, plots: list[str]) -> list[str]:
    """The "Measured" section: a row per point, whether the poses agree, the plots."""
    lines = ["", "## Measured", "",
             "Compute and communication apart: `eval` is the workers' fitness seconds per frame (summed over "
             "workers), `master` the master's own swarm and checks, `wait` the master blocked on reports; "
             "bytes are per worker and frame (median over workers); CPU is each process's share of a core "
             "after frame 0; worker CPU is each worker's CPU seconds per frame (its evaluations and its messages); "
             "core wait is the time a process was runnable but had no core, per frame.", "",
             "| point | sub-swarms | frame ms | efficiency | eval ms | master ms | wait ms | down kB | up kB | "
             "CPU master / maps / workers | worker CPU ms | core wait ms master / workers | error mm |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [_measured_row(p, results["efficiency"]) for p in results["points"]]
    if results["poses_identical"] is not None:
        lines += ["", "poses.csv byte for byte identical between points with the same swarms (every strong "
                  "point; the weak points of one worker count), whatever the workers and the delay: "
                  + ("yes" if results["poses_identical"] else "**no**") + "."]
    lines += ["", "The eval, master and wait seconds are medians over the frames after frame 0 of each "
              "journal record's split (`runtime`, docs/formats.md)."]
    lines += [""] + [f"![{name}]({name})" for name in plots]
    return lines


def _measured_row(p: dict, efficiency: dict[str, float]) -> str:
    """One measured point's row of the "Measured" table."""
    split, cpu = p["split_later_frames"], p["cpu_share_after_frame0"]
    down = statistics.median(p["bytes_down_per_worker_frame"]) / 1e3
    up = statistics.median(p["bytes_up_per_worker_frame"]) / 1e3
    workers_cpu = ", ".join(f"{c:.2f}" for c in cpu["workers"])
    worker_ms = ", ".join(_ms(c) for c in p["worker_cpu_s_per_frame"])
    waits = f"{_ms(p['master_runq_s_per_frame'])} / " + ", ".join(_ms(w) for w in p["worker_runq_s_per_frame"])
    error = f"{p['accuracy']['mean_mm']:.1f}" if p["accuracy"] else "-"
    return (f"| {p['name']} | {p['subswarms']} | {_ms(p['frame_s'])} | "
            f"{_pct(efficiency.get(p['name'], math.nan))} | {_ms(split.get('worker_eval_s', math.nan))} | "
            f"{_ms(split.get('master_work_s', math.nan))} | {_ms(split.get('barrier_wait_s', math.nan))} | "
            f"{down:.1f} | {up:.1f} | {cpu['master']:.2f} / {cpu['maps']:.2f} / {workers_cpu} | {worker_ms} | "
            f"{waits} | {error} |")


def _model_lines(m: dict) -> list[str]:
    """The "Model" section: the fitted constants and each point measured against its prediction."""
    c = m["constants"]
    lines = ["", "## Model", "", "frame = max(busiest worker, master, cores) + S (sigma + rtt) + bytes "
             "(`hmcpso_dist/scaling/model.py`). Constants fitted on "
             f"`{m['fitted_on']}`: c = {c['eval_s'] * 1e6:.1f} us per evaluation, m = "
             f"{c['master_report_s'] * 1e6:.1f} us per report beyond its evaluations, v = "
             f"{c.get('reevaluations_per_report', 0.0):.2f} re-evaluations per report (every report drawn), "
             f"sigma = {c['sync_stage_s'] * 1e3:.2f} ms per stage, "
             f"maps = {c['maps_cpu_s'] * 1e3:.1f} ms CPU per frame. The round trip given to the model is the one "
             "measured above.", "",
             "| point | measured ms | predicted ms | error | core wait / frame | wall |",
             "| --- | --- | --- | --- | --- | --- |"]
    for row in m["check"]:
        lines.append(f"| {row['name']}{' (fit)' if row['fit'] else ''} | {_ms(row['measured_s'])} | "
                     f"{_ms(row['predicted_s'])} | {row['error'] * 100:+.0f} % | {_pct(row['core_wait_share'])} | "
                     f"{_wall_name(row['wall'])} |")
    lines += ["", f"Median absolute error over the predicted points: {_pct(m['median_error'])}. Core wait / frame "
              "is the longest time one process of the point was runnable with no free core, over the frame time: "
              "other work on the machine, which the model does not know of.", ""]
    return lines


def _prediction_lines(m: dict) -> list[str]:
    """The "Predictions" section: the model's frame time, split and efficiency on other machines and links."""
    lines = ["## Predictions", "",
             f"Bytes per worker and frame as measured here: {m['bytes_down_per_worker_frame'] / 1e3:.1f} kB to it, "
             f"{m['bytes_up_per_subswarm_frame'] / 1e3:.1f} kB from it per sub-swarm. Each worker on a core of its "
             "own, the master on two, every link at the rate given. The maps child on cores of its own: these "
             "are the search's frame and efficiency; a frame cannot be shorter than the maps' "
             f"{m['predictions'][0]['maps_cpu_s'] * 1e3 if m['predictions'] else math.nan:.1f} ms CPU on one core "
             "(`model.predictions`).", "",
             "Compute is max(busiest worker, master, cores); communication is the synchronisation, the round "
             "trips and the bytes. q is the spot check's fraction of reports re-evaluated (1: all; "
             "every stage's winner always is); efficiency is against 1 worker at the same q.", "",
             "| q | mode | workers | rtt ms | Gbit/s | frame ms | compute ms | communication ms | efficiency | wall |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in m["predictions"]:
        t = r["terms"]
        compute, communication = max(t["worker"], t["master"], t["cores"]), t["sync"] + t["rtt"] + t["bytes"]
        lines.append(f"| {r['spot_check']:g} | {r['mode']} | {r['workers']} | {r['rtt_s'] * 1e3:g} | "
                     f"{r['rate_bit_s'] / 1e9:g} | "
                     f"{_ms(r['frame_s'])} | {_ms(compute)} | {_ms(communication)} | {_pct(r['efficiency'])} | "
                     f"{_wall_name(r['wall'])} |")
    return lines


def _target_lines(t: dict) -> list[str]:
    """The "Targets" section: each target against what this experiment got."""
    gain = t["accuracy_gain_2_to_8_subswarms_mm"]
    by_q = t.get("predicted_weak_efficiency_32_by_spot_check", {})
    others = "; ".join(f"q = {q}: {_pct(e)}" for q, e in by_q.items() if float(q) != model.PREDICTED_SPOT_CHECKS[0])
    return ["", "## Targets", "", "| target | goal | got |", "| --- | --- | --- |",
            f"| model median error | <= {TARGET_MODEL_ERROR * 100:.0f} % | {_pct(t['model_median_error'])} |",
            f"| strong efficiency, 2 workers, here | >= {TARGET_STRONG_EFFICIENCY_2 * 100:.0f} % | "
            f"{_pct(t['strong_efficiency_2_workers'])} |",
            f"| predicted weak efficiency, 32 workers, 0.1 ms, 10 Gbit/s, spot check "
            f"q = {model.PREDICTED_SPOT_CHECKS[0]:g} | >= {TARGET_WEAK_EFFICIENCY_32 * 100:.0f} % | "
            f"{_pct(t['predicted_weak_efficiency_32'])}{f' ({others})' if others else ''} |",
            f"| accuracy gain, 2 -> 8 sub-swarms | measured | "
            f"{'-' if math.isnan(gain) else f'{gain:.1f} mm'} |", ""]


def _wall_name(key: str) -> str:
    return "sub-swarms (workers beyond them stand by)" if key == "subswarms" else model.WALLS[key]


def _clean(value):
    """``value`` with NaN and infinities as None, so that scaling.json is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def write(results: dict, out: Path) -> str:
    """Analyse ``results`` and write scaling.json, scaling.md and the plots into ``out``; the Markdown."""
    results = analyse(results)
    plots = _plots(results, out)
    text = markdown(results, plots)
    atomic_write_text(out / "scaling.json", json.dumps(_clean(results), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "scaling.md", text)
    return text
