"""A performance model of one frame: evaluation, cores, per-stage synchronisation, round trip, master work, bytes.

One regular frame runs ``S`` hierarchy stages (6) of ``I`` iterations, the
initial evaluation included. ``K`` sub-swarms of ``p`` particles run on ``W``
workers; the master runs its own swarm of ``p_m`` particles and checks ``K *
R`` reports a stage, ``R = 1 + ceil((I - 1) / r)`` at ``report_every = r``
(docs/architecture.md, "Data flow of one frame"). With ``c`` the seconds of
one evaluation, a frame's terms are

* busiest worker: ``S * (ceil(K / W) * p * I * c + tail)`` (a worker beyond ``K`` stands by), where
  ``tail = p_m * l * c + K * m_q`` is the master's last span, which can only start once the
  slowest sub-swarm's last report is in: ``l = ((I - 2) mod r) + 1`` iterations (a worker runs
  its sub-swarms by turns, one report interval each, so the master's earlier spans overlap
  the workers' work; workers/host.py);
* master: ``S * max(p_m * I * c, K * R * m_q)``: the master computes its own
  swarm's spans in a thread beside the loop that takes the reports in
  (master/own_iterations.py), so a stage costs it the longer of the two, not
  their sum (the model gives the master two cores); ``m_q`` is the master's
  work per report beyond its own swarm's evaluations: a fixed part ``m``
  (taking the report in: decoding, validation, checks, bookkeeping) and its
  re-evaluations of reported bests, ``m_q = m + c (1 + q (V - 1)) / (K R)``.
  A stage re-evaluates its winner whatever ``q`` (the one final best the
  outcome reads) and, of the ``V - 1`` others, the drawn ones, ``q`` of them
  (docs/protocol.md, "What the master checks"), ``q`` being the spot check's
  fraction. ``V = min(K R v, I)`` is a stage's re-evaluations when every
  report is drawn (``--spot-check 1``): ``v`` a report, as fitted, but never
  more than one p^S_g a master iteration and the winner;
* cores: everything's CPU over the ``C`` cores,
  ``(S * ((K p + p_m) I c + K R m_q) + maps) / C``, ``maps`` the maps child's CPU per frame;
* synchronisation: ``S * (sigma + rtt)``: at every stage's end the last report
  has to come back and the next stage message go out, ``sigma`` being what
  that costs with no delay;
* bytes: ``max(B_down / L, W * B_down / M) + B_up / L``, ``B_down`` and ``B_up``
  a worker's bytes per frame (the maps, sent to every live worker, dominate),
  ``L`` a worker's link rate and ``M`` the master's: a worker cannot start
  before its maps have arrived, and the master's link carries every copy.

frame = max(busiest worker, master, cores) + synchronisation + bytes. The
term that dominates a configuration is its wall. ``c``, ``m``, ``v``, ``sigma``
and ``maps`` are this machine's constants, fitted from one measured point (the
1-worker strong run with the smallest delay, measured with every report
re-evaluated, :func:`fit`); every other point is predicted and compared
(:func:`check`).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import asdict, dataclass, replace


@dataclass(frozen=True)
class Machine:
    """Per-machine constants, seconds."""

    eval_s: float  # c: one evaluation
    master_report_s: float  # m: the master's work per report beyond its evaluations and re-evaluations
    sync_stage_s: float  # sigma: a stage's end with no delay
    maps_cpu_s: float  # the maps child's CPU per frame
    reevaluations_per_report: float = 0.0  # v: the master's re-evaluations a report when every report is drawn


@dataclass(frozen=True)
class Config:
    """One configuration to predict."""

    workers: int
    subswarms: int
    subswarm_particles: int
    master_particles: int
    iterations: int
    cores: float
    rtt_s: float
    bytes_down: float  # per worker and frame
    bytes_up: float  # per worker and frame
    link_bit_s: float = math.inf  # each worker's link
    master_link_bit_s: float = math.inf  # the master's link, shared by every worker
    stages: int = 6
    report_every: int = 10
    spot_check: float = 1.0  # q: the fraction of reports drawn for re-evaluation (--spot-check)

    @property
    def last_interval(self) -> int:
        """Iterations in a stage's last report interval (those after the initialisation, by ``report_every``)."""
        return (self.iterations - 2) % self.report_every + 1

    @property
    def reports_per_stage(self) -> int:
        """Reports of one sub-swarm in one stage: the initialisation's, then one every ``report_every``."""
        return 1 + math.ceil((self.iterations - 1) / self.report_every)


#: The spot-check fractions predicted: hmcpso-master's default, every report re-evaluated
#: (``master.reevaluation.DEFAULT_SPOT_CHECK``, which this core package cannot import; a test holds them
#: equal), and a 5 % sample, about the most a sample can save (docs/scaling.md, "Spot checks").
PREDICTED_SPOT_CHECKS = (1.0, 0.05)

#: Names of the terms, as the report prints them.
WALLS = {"worker": "evaluation on the busiest worker (then the master's last span)", "master": "the master's own work",
         "cores": "cores (CPU of all processes over the cores)", "sync": "per-stage synchronisation",
         "rtt": "round trip", "bytes": "bytes on the links"}


def stage_reevaluations(machine: Machine, config: Config) -> float:
    """The master's re-evaluations a stage at the spot check's ``q``: ``1 + q (V - 1)`` (module docstring);
    none where the fitted point re-evaluated none (``v = 0``: a master that checks nothing)."""
    every = min(config.subswarms * config.reports_per_stage * machine.reevaluations_per_report, config.iterations)
    if every <= 0:
        return 0.0
    return 1 + config.spot_check * (max(1.0, every) - 1)


def report_work_s(machine: Machine, config: Config) -> float:
    """``m_q``, the master's seconds per report beyond its own swarm's evaluations: the fixed part and
    the re-evaluations at the spot check's ``q`` (module docstring)."""
    reports = config.subswarms * config.reports_per_stage
    return machine.master_report_s + machine.eval_s * stage_reevaluations(machine, config) / reports


def terms(machine: Machine, config: Config) -> dict[str, float]:
    """The frame's terms in seconds (module docstring): ``worker``, ``master``, ``cores``, ``sync``,
    ``rtt``, ``bytes``."""
    c, k, s = machine.eval_s, config.subswarms, config.stages
    p, pm, i = config.subswarm_particles, config.master_particles, config.iterations
    reports, m = k * config.reports_per_stage, report_work_s(machine, config)
    tail = pm * config.last_interval * c + k * m
    worker = s * (math.ceil(k / config.workers) * p * i * c + tail)
    master = s * max(pm * i * c, reports * m)  # its swarm in a thread beside the intake
    cpu = s * ((k * p + pm) * i * c + reports * m) + machine.maps_cpu_s
    down_bits, up_bits = 8 * config.bytes_down, 8 * config.bytes_up
    link = max(down_bits / config.link_bit_s, config.workers * down_bits / config.master_link_bit_s)
    return {"worker": worker, "master": master, "cores": cpu / config.cores, "sync": s * machine.sync_stage_s,
            "rtt": s * config.rtt_s, "bytes": link + up_bits / config.link_bit_s}


def frame_s(machine: Machine, config: Config) -> float:
    """Predicted seconds per regular frame."""
    t = terms(machine, config)
    return max(t["worker"], t["master"], t["cores"]) + t["sync"] + t["rtt"] + t["bytes"]


def wall(machine: Machine, config: Config) -> str:
    """The term that dominates the frame (a key of :data:`WALLS`); strong scaling past its sub-swarms
    is named for them."""
    t = terms(machine, config)
    name = max(t, key=t.get)
    if name == "worker" and config.workers > config.subswarms:
        return "subswarms"
    return name


def fit(point: dict, iterations: int, stages: int, report_every: int, cores: float, rtt_s: float = 0.0) -> Machine:
    """This machine's constants from one measured point (a dict of ``experiment.run_point``) whose
    links had the round trip ``rtt_s`` added (measured).

    ``c`` is the workers' evaluation seconds over their evaluations; ``v`` the master's re-evaluations
    over its reports (the point's ``reevaluations_per_frame``, every report drawn; 0 when the point has
    none); ``m`` the master's work beyond its own swarm's evaluations and ``v c`` over its reports;
    ``maps`` the maps child's CPU; ``sigma`` what is left of the frame time per stage once the other
    terms are taken out.
    """
    split = point["split_later_frames"]
    k, p = point["subswarms"], 5
    pm = point["particles"] - k * p
    c = split["worker_eval_s"] / (stages * k * p * iterations)
    reports = stages * k * (1 + math.ceil((iterations - 1) / report_every))
    reevaluations = point.get("reevaluations_per_frame", 0.0)
    v = reevaluations / reports if math.isfinite(reevaluations) else 0.0
    intake = split.get("master_intake_cpu_s", math.nan)
    if math.isfinite(intake):  # the CPU of the master's intake, measured in the run: no wait for a core in it
        m = intake / reports
    else:  # a point measured before the intake was timed apart: its work, less its swarm and re-evaluations
        m = max(0.0, (split["master_work_s"] - stages * pm * iterations * c) / reports - v * c)
    base = Machine(c, m, 0.0, point["maps_cpu_s_per_frame"], v)
    config = config_of(point, iterations, stages, report_every, cores, rtt_s)
    sigma = max(0.0, (point["frame_s"] - frame_s(base, config)) / stages)
    return replace(base, sync_stage_s=sigma)


def config_of(point: dict, iterations: int, stages: int, report_every: int, cores: float, rtt_s: float,
              **links) -> Config:
    """The model's configuration of a measured point (bytes as measured, median over workers)."""
    k = point["subswarms"]
    return Config(workers=point["workers"], subswarms=k, subswarm_particles=5,
                  master_particles=point["particles"] - 5 * k, iterations=iterations, cores=cores, rtt_s=rtt_s,
                  bytes_down=statistics.median(point["bytes_down_per_worker_frame"]),
                  bytes_up=statistics.median(point["bytes_up_per_worker_frame"]), stages=stages,
                  report_every=report_every, **links)


def check(machine: Machine, points: list[dict], iterations: int, stages: int, report_every: int, cores: float,
          measured_rtt: dict[str, float]) -> list[dict]:
    """Predicted against measured frame time for every point; ``error`` is (predicted - measured) / measured,
    ``core_wait_share`` the largest time any process of the point waited for a core, over the frame time
    (the model knows nothing of other work on the machine: a large share explains a large error).

    ``measured_rtt`` maps a delay (``f"{delay_s:g}"``) to the round trip the relay really added, which is
    what the model is given (not the requested delay)."""
    rows = []
    for point in points:
        config = config_of(point, iterations, stages, report_every, cores, measured_rtt[f"{point['delay_s']:g}"])
        predicted = frame_s(machine, config)
        waits = [point.get("master_runq_s_per_frame", math.nan), *point.get("worker_runq_s_per_frame", [])]
        rows.append({"name": point["name"], "measured_s": point["frame_s"], "predicted_s": predicted,
                     "core_wait_share": max(waits) / point["frame_s"],
                     "error": (predicted - point["frame_s"]) / point["frame_s"], "wall": wall(machine, config)})
    return rows


def scaled(mode: str, workers: int, iterations: int, rtt_s: float, rate_bit_s: float, bytes_down: float,
           bytes_up_per_subswarm: float, stages: int = 6, report_every: int = 10, spot_check: float = 1.0) -> Config:
    """A cluster configuration: each worker on a core of its own, the master on two (its loop and the
    maps child), every link and the master's at ``rate_bit_s``, a fraction ``spot_check`` of the reports
    drawn for re-evaluation. Strong: the paper's 3 x 5 + 5; weak: one sub-swarm of 5 per worker."""
    k = 3 if mode == "strong" else workers
    owned = math.ceil(k / workers)
    return Config(workers=workers, subswarms=k, subswarm_particles=5, master_particles=5, iterations=iterations,
                  cores=workers + 2, rtt_s=rtt_s, bytes_down=bytes_down,
                  bytes_up=bytes_up_per_subswarm * owned,
                  link_bit_s=rate_bit_s, master_link_bit_s=rate_bit_s, stages=stages, report_every=report_every,
                  spot_check=spot_check)


def efficiency(machine: Machine, mode: str, config: Config, one: Config) -> float:
    """Strong: ``T(1) / (W T(W))``; weak: ``T(1) / T(W)``, ``one`` being the 1-worker configuration."""
    ratio = frame_s(machine, one) / frame_s(machine, config)
    return ratio / config.workers if mode == "strong" else ratio


def predictions(machine: Machine, iterations: int, bytes_down: float, bytes_up_per_subswarm: float,
                workers=(8, 32, 128, 512), rtts_s=(1e-4, 1e-3), rates_bit_s=(1e9, 1e10),
                spot_checks=PREDICTED_SPOT_CHECKS) -> list[dict]:
    """Predicted frame time, efficiency and wall for every spot check x mode x workers x round trip x
    rate; a configuration's efficiency is against 1 worker at the same spot check.

    The maps child's CPU is left out of the terms: on a cluster it has cores of its own (it builds
    frame ``k + 1``'s maps during frame ``k``), where pooled with the workers' it would make a
    1-worker point core-bound that the 32-worker point is not, and weak efficiency read over 100 %.
    So these are the search's frame and efficiency; each row's ``maps_cpu_s`` is the maps' CPU a
    frame, the floor a frame cannot go below with the maps on one core.
    """
    maps_cpu_s = machine.maps_cpu_s
    machine = replace(machine, maps_cpu_s=0.0)
    rows = []
    for q in spot_checks:
        for mode in ("strong", "weak"):
            for rtt in rtts_s:
                for rate in rates_bit_s:
                    one = scaled(mode, 1, iterations, rtt, rate, bytes_down, bytes_up_per_subswarm, spot_check=q)
                    for w in workers:
                        config = scaled(mode, w, iterations, rtt, rate, bytes_down, bytes_up_per_subswarm,
                                        spot_check=q)
                        rows.append({"spot_check": q, "mode": mode, "workers": w, "rtt_s": rtt, "rate_bit_s": rate,
                                     "frame_s": frame_s(machine, config),
                                     "efficiency": efficiency(machine, mode, config, one),
                                     "wall": wall(machine, config), "terms": terms(machine, config),
                                     "maps_cpu_s": maps_cpu_s})
    return rows


def as_dict(machine: Machine) -> dict:
    """The constants for scaling.json."""
    return asdict(machine)
