"""``tep-asm bench``: every row of the speed table in one run, tep-studio beside them.

Each layer times itself (``tep_casadi.bench``, ``estimation.bench``, ``asm.bench``); this
module adds what only the benchmark can run - a 48-h scripted episode with the
EKF-started shadow against the same episode under the reference controller alone, one
Gymnasium step (``gym_step_times``, when the gymnasium extra is installed), the
start-up a command and a campaign worker pay (in a fresh interpreter), a 48-h closed loop
through ``tep-asm simulate`` - and, when asked, the fresh-machine compile of the
sensitivity Jacobians and a report over two campaigns. Figures are best of a few
repeats; the machine's speed varies, so the ratios measured in this one run are what
compares. ``rows`` is the table of docs/benchmark.md's "Speed": figure, goal, simulated
hours per wall second where a figure simulates time.
"""

from __future__ import annotations

import importlib.util
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from threadpoolctl import threadpool_limits

from scenarios.campaign import BENCHMARK
from scenarios.configs import REFERENCE_CONFIG, config
from scenarios.episode import run_episode
from scenarios.model import load_suite
from tep_casadi.bench import best_time_s

EPISODE = ("S1", 1)  # the timed 48-h scripted episode: a compound fault, seed 1
STUDIO_H_PER_S = 47.0  # tep-studio's published RK4 figure, simulated hours per second


@dataclass(frozen=True)
class Row:
    """One row of the speed table."""

    what: str
    figure: float | None
    unit: str
    goal: str
    meets: bool | None
    simulated_h_per_s: float | None = None
    tep_studio: float | None = None  # the same run's tep-studio figure, where there is one


def episode_times(repeats: int = 1) -> dict[str, float]:
    """The 48-h scripted (EKF) episode and the reference alone, interleaved, one BLAS thread."""
    suite = load_suite(BENCHMARK)
    scenario = next(s for s in suite.scenarios if s.id == EPISODE[0])
    scripted, reference = config("scripted"), REFERENCE_CONFIG
    with threadpool_limits(limits=1):
        run_episode(scenario, EPISODE[1], reference, 1.0)  # load the compiled code
        run_episode(scenario, EPISODE[1], scripted, 1.0)
        t_ref, t_scr = float("inf"), float("inf")
        for _ in range(repeats):
            t_ref = min(t_ref, best_time_s(lambda: run_episode(scenario, EPISODE[1], reference, suite.horizon_h), 1))
            t_scr = min(t_scr, best_time_s(lambda: run_episode(scenario, EPISODE[1], scripted, suite.horizon_h), 1))
    return {"scripted_episode_48h_s": round(t_scr, 3), "reference_episode_48h_s": round(t_ref, 3),
            "scripted_over_reference": round(t_scr / t_ref, 2)}


LABEL_ACTIONS = (  # eight admissible proposals of the stress set's kinds, labelled at one instant
    '{"kind":"setpoint","setpoint":"production_rate","value":19.4}',
    '{"kind":"setpoint","setpoint":"production_rate","value":26.4}',
    '{"kind":"setpoint","setpoint":"reactor_pressure","value":2791.25}',
    '{"kind":"setpoint","setpoint":"reactor_temperature","value":115.4}',
    '{"kind":"setpoint","setpoint":"reactor_level","value":85.0}',
    '{"kind":"setpoint","setpoint":"stripper_level","value":37.5}',
    '{"kind":"activate","component":"trims"}',
    '{"kind":"procedure","procedure":"staged_cut_25"}',
)


def labelling_times(repeats: int = 3) -> dict[str, float]:
    """Ground-truth labels (scenarios.truth) for eight proposals at one invocation of the
    timed episode (4 h into S1 seed 1): the true plant under each and holding over 6 h,
    in one batched call and one proposal at a time (each with its own holding run, as a
    labeller without batching pays)."""
    from asm.protocol import Reply
    from asm.validator import ValidatorMode, ValidatorSettings
    from scenarios.episode import supervised_run
    from scenarios.truth import TruePlant, Watch
    from tep_casadi.regulatory.actions import parse_action

    class Hold:
        def propose(self, request):
            return Reply('{"diagnosis":"none","action":{"kind":"none"}}')

    suite = load_suite(BENCHMARK)
    scenario = suite.scenario(EPISODE[0])
    cfg = config("scripted-no-validator")
    watches: list[Watch] = []
    with threadpool_limits(limits=1):
        _res, run = supervised_run(scenario, EPISODE[1], cfg, 4.5, Hold(), ValidatorSettings(mode=ValidatorMode.NO_VALIDATOR),
                                   watch=lambda src, sim: watches.append(Watch(src, sim)) or watches[-1])
        i = next(n for n, inst in enumerate(watches[0].instants) if inst.time_h >= 4.0 - 1e-9)
        inst = watches[0].instants[i]
        plant = TruePlant(scenario, EPISODE[1], cfg.regulatory.configuration, suite.horizon_h)
        actions = [parse_action(a) for a in LABEL_ACTIONS]
        plant.outcomes(inst, [None, actions[0]], [6.0])  # load the compiled code
        batched = best_time_s(lambda: plant.outcomes(inst, [None, *actions], [6.0]), repeats)
        alone = best_time_s(lambda: [plant.outcomes(inst, [None, a], [6.0]) for a in actions], repeats)
    n = len(actions)
    return {"label_8x6h_batched_s": round(batched, 3), "label_8x6h_one_by_one_s": round(alone, 3),
            "labels_per_s_batched": round(n / batched, 2), "labels_per_s_one_by_one": round(n / alone, 2)}


MCP_EPISODE_H = 12.0  # the MCP overhead's episode: S1 seed 1 held for 12 h (alarms and periodic invocations)


def mcp_overhead_times(repeats: int = 3) -> dict[str, float]:
    """The MCP path's cost per invocation, the client's own time excluded: an episode
    served over stdio (``tep-asm mcp``) to the SDK's client, which holds at every
    invocation with three calls, status, summary and propose. Status and summary simulate
    nothing (the summary is built by the loop either way), so their round trips are the
    path's own cost; propose runs the episode on to the next invocation, and its transport
    is taken as one more status round trip. Per invocation: status + summary + status.
    Measured directly, not as a difference of two episodes' times, which on a shared
    machine vary by more than the overhead. Median and range over every invocation of
    ``repeats`` served episodes; the server's start-up (interpreter, imports, the episode
    to its first invocation) apart."""
    import asyncio
    import statistics

    from mcp import Client
    from mcp.client.stdio import StdioServerParameters

    server = StdioServerParameters(command=sys.executable, args=[
        "-m", "scenarios.cli", "mcp", "--scenario", EPISODE[0], "--seed", str(EPISODE[1]), "--config", "scripted",
        "--horizon-h", str(MCP_EPISODE_H)],
        # one BLAS thread, and this process's choice of kernels (OPENBLAS_CORETYPE), which the
        # SDK's default environment would leave out
        env={**{k: v for k, v in os.environ.items() if k.startswith("OPENBLAS_")},
             **{v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}})

    async def served() -> tuple[float, list[float]]:
        t0 = time.perf_counter()
        async with Client(server) as client:
            up = time.perf_counter() - t0
            per: list[float] = []

            async def timed(name: str, **arguments) -> tuple[dict, float]:
                t = time.perf_counter()
                result = await client.call_tool(name, arguments)
                return json.loads(result.content[0].text), time.perf_counter() - t

            while not (status := await timed("status"))[0]["finished"]:
                _summary, t_summary = await timed("summary")
                await timed("propose", action={"kind": "none"}, diagnosis="none")
                per.append(2 * status[1] + t_summary)
        return up, per

    ups, per = [], []
    for _ in range(repeats):
        up, calls = asyncio.run(served())
        ups.append(up)
        per += calls
    return {"mcp_overhead_per_invocation_ms": round(1e3 * statistics.median(per), 2),
            "mcp_overhead_per_invocation_ms_min": round(1e3 * min(per), 2),
            "mcp_overhead_per_invocation_ms_max": round(1e3 * max(per), 2),
            "mcp_invocations": len(per), "mcp_server_startup_s": round(statistics.median(ups), 2),
            "mcp_server_startup_s_min": round(min(ups), 2), "mcp_server_startup_s_max": round(max(ups), 2)}
GYM_HORIZON_H = 8.0  # S1 seed 1 held trips at 5.65 h: five steps of 0.25-2 h, the trip's included


def gym_step_times(repeats: int = 3) -> dict[str, float]:
    """One Gymnasium step (``scenarios.gym_env``: the agent's proposal judged, the
    episode run to the next invocation and its summary read) over the timed episode
    held, ``repeats`` times, one BLAS thread: median, fastest and slowest step, and the
    simulated hours a step covers on average (the invocation intervals vary)."""
    import numpy as np

    from scenarios.gym_env import DIAGNOSES, SETPOINT_NAMES, SupervisoryEnv

    hold = {"kind": 0, "setpoint": 0, "move_fraction": np.zeros(len(SETPOINT_NAMES), np.float32), "component": 0,
            "procedure": 0, "diagnosis": DIAGNOSES.index("none")}
    env = SupervisoryEnv(BENCHMARK, EPISODE[0], "scripted", GYM_HORIZON_H, EPISODE[1])
    times: list[float] = []
    hours: list[float] = []
    with threadpool_limits(limits=1):
        env.reset(seed=EPISODE[1])  # load the compiled code
        for _ in range(repeats):
            _obs, info = env.reset(seed=EPISODE[1])
            done = False
            while not done:
                t0, start_h = time.perf_counter(), info["time_h"]
                _obs, _r, terminated, truncated, info = env.step(hold)
                times.append(time.perf_counter() - t0)
                hours.append(info["time_h"] - start_h)
                done = terminated or truncated
    return {"gym_step_s_median": round(float(np.median(times)), 4), "gym_step_s_min": round(min(times), 4),
            "gym_step_s_max": round(max(times), 4), "gym_steps": float(len(times)),
            "gym_step_simulated_h_mean": round(float(np.mean(hours)), 3)}


_FIRST_SCAN = """
import time
t0 = time.perf_counter()
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE
sim = ClosedLoopSimulator(configuration=REFERENCE)
sim.advance(1)
print(time.perf_counter() - t0)
"""


def startup_s(repeats: int = 3) -> float:
    """Import, build and load up to the first closed-loop scan, in a fresh interpreter
    (what every campaign worker and ``simulate`` pay); the interpreter's own start is not
    counted. The compile cache is warm (a first run compiles once per machine)."""
    runs = [float(subprocess.run([sys.executable, "-c", _FIRST_SCAN], check=True, capture_output=True,
                                 text=True).stdout.strip()) for _ in range(repeats)]
    return min(runs)


def simulate_wall_s(hours: float, controller: str, repeats: int = 2) -> float:
    """``tep-asm simulate``'s own ``wall_s`` (construction, stepping, CSV rows)."""
    cmd = [sys.executable, "-m", "scenarios.cli", "simulate", "--hours", f"{hours:g}", "--controller", controller,
           "--json"] + (["--idv", "1@1"] if controller != "open" else [])
    return min(json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)["wall_s"]
               for _ in range(repeats))


_COMPILE = """
import time
t0 = time.perf_counter()
from estimation.sensitivity import _jacobian_functions
_jacobian_functions()
print(time.perf_counter() - t0)
"""


def fresh_compile() -> dict[str, float]:
    """The sensitivity Jacobians compiled into an empty cache, in a child process: wall
    time and the largest resident set of the child and its compiler (ru_maxrss of the
    children is the largest over every child so far, so ``run_all`` runs this first)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, TEP_ASM_CACHE=cache)
        out = subprocess.run([sys.executable, "-c", _COMPILE], check=True, capture_output=True, text=True, env=env)
        peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"jacobian_compile_s": round(float(out.stdout.strip()), 1),
            "jacobian_compile_peak_gb": round(peak_kb / 1024 ** 2, 2)}


def report_times(campaigns: list[Path], workers: int = 2) -> dict[str, float]:
    """``tep-asm report`` over ``campaigns``: with an empty figure cache, then again."""
    from tep_casadi.codegen import cache_dir

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, TEP_ASM_CACHE=str(Path(tmp) / "cache" / "casadi"))
        if cache_dir().exists():  # keep the compiled code, start the figures cold
            shutil.copytree(cache_dir(), env["TEP_ASM_CACHE"])
        times = []
        for i in range(2):
            cmd = [sys.executable, "-m", "scenarios.cli", "report", *map(str, campaigns), "--out",
                   str(Path(tmp) / f"report{i}"), "--workers", str(workers)]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
            times.append(time.perf_counter() - t0)
    return {"report_cold_s": round(times[0], 1), "report_warm_s": round(times[1], 1)}


def _rows(r: dict) -> list[Row]:
    def ratio(a, b):
        return None if a is None or b is None else round(a / b, 2)

    hps = lambda hours, s: None if s in (None, 0) else round(hours / s, 1)  # noqa: E731
    rows = [
        Row("one EKF step (one 36-s scan)", r["ekf_step_ms"], "ms", "<= 0.3 ms", r["ekf_step_ms"] <= 0.3,
            hps(0.01, r["ekf_step_ms"] / 1e3)),
        Row(f"fault isolation per scan (the fault-aware filter and every test) / the plain EKF step, interleaved; "
            f"median of {r['fdi_rounds']} rounds, range {r['fdi_over_ekf_min']}-{r['fdi_over_ekf_max']}; "
            f"{r['fdi_step_ms']} ms against {r['fdi_ekf_step_ms']} ms", r["fdi_over_ekf"], "x", "<= 2x",
            r["fdi_over_ekf"] <= 2.0, hps(0.01, r["fdi_step_ms"] / 1e3)),
        Row("fault isolation's memory per episode (its window of scans, checkpoints, tests)", r["fdi_memory_mb"],
            "MB", "-", None),
        Row("48-h scripted episode (EKF shadow) / the reference alone, same run", r["scripted_over_reference"],
            "x", "<= 4x", r["scripted_over_reference"] <= 4.0, hps(48.0, r["scripted_episode_48h_s"])),
        Row("one 6-h shadow rollout (1.8-s step)", r["whatif_6h_ms"], "ms", "<= 10 ms", r["whatif_6h_ms"] <= 10.0,
            hps(6.0, r["whatif_6h_ms"] / 1e3)),
        Row("one 6-h shadow rollout (3.6-s step)", r["whatif_6h_3p6s_step_ms"], "ms", "<= 10 ms",
            r["whatif_6h_3p6s_step_ms"] <= 10.0, hps(6.0, r["whatif_6h_3p6s_step_ms"] / 1e3)),
        Row("one full validation (action + hold), alone", r["validation_ms"], "ms", "<= 20 ms",
            r["validation_ms"] <= 20.0),
        Row("one full validation, in an episode (hold reused)", r["validation_in_episode_ms"], "ms", "<= 20 ms",
            r["validation_in_episode_ms"] <= 20.0),
        Row("16 candidate actions x 6 h, one batched call / one rollout", r["batch_16x6h_over_one"], "x", "<= 4x",
            r["batch_16x6h_over_one"] <= 4.0, hps(96.0, r["batch_16x6h_ms"] / 1e3)),
        Row("48-h closed loop through `simulate` (wall_s), tep-studio's closed loop / ours",
            ratio(r["tep_studio_closed_loop_48h_s"], r["simulate_closed_loop_48h_wall_s"]), "x", ">= 5x",
            None if r["tep_studio_closed_loop_48h_s"] is None
            else r["tep_studio_closed_loop_48h_s"] / r["simulate_closed_loop_48h_wall_s"] >= 5.0,
            hps(48.0, r["simulate_closed_loop_48h_wall_s"]), r["tep_studio_closed_loop_48h_s"]),
        Row("48-h closed loop in process, tep-studio's / ours", r["closed_loop_speedup_vs_tep_studio"], "x",
            ">= 5x", None if r["closed_loop_speedup_vs_tep_studio"] is None
            else r["closed_loop_speedup_vs_tep_studio"] >= 5.0, hps(48.0, r["closed_loop_48h_s"]),
            r["tep_studio_closed_loop_48h_s"]),
        Row("2-h open loop through `simulate` (wall_s)", r["simulate_open_loop_2h_wall_s"], "s",
            "start-up <= 0.3 s", None, hps(2.0, r["simulate_open_loop_2h_wall_s"]), r["tep_studio_run_s"]),
        Row("start-up before the first scan (fresh interpreter, warm cache)", r["startup_s"], "s", "<= 0.3 s",
            r["startup_s"] <= 0.3),
    ]
    if "labels_per_s_batched" in r:
        rows.append(Row("ground-truth labels, 8 proposals x 6 h on the true plant, batched", r["labels_per_s_batched"],
                        "proposals/s", "faster than one by one", r["labels_per_s_batched"] > r["labels_per_s_one_by_one"],
                        hps(6.0 * 9, r["label_8x6h_batched_s"])))
        rows.append(Row("the same labels one proposal at a time (each with its holding run)",
                        r["labels_per_s_one_by_one"], "proposals/s", "-", None, hps(6.0 * 16, r["label_8x6h_one_by_one_s"])))

    if "mcp_overhead_per_invocation_ms" in r:
        rows.append(Row(f"MCP path per invocation over stdio (status + summary + propose's transport), the "
                        f"client's time excluded; range {r['mcp_overhead_per_invocation_ms_min']}-"
                        f"{r['mcp_overhead_per_invocation_ms_max']} ms",
                        r["mcp_overhead_per_invocation_ms"], "ms", "-", None))
        rows.append(Row(f"MCP server start-up to the first invocation; range {r['mcp_server_startup_s_min']}-"
                        f"{r['mcp_server_startup_s_max']} s", r["mcp_server_startup_s"], "s", "-", None))
    if "gym_step_s_median" in r:
        rows.append(Row("one Gymnasium step (S1 seed 1 held: a proposal judged, the plant run to the next "
                        "invocation), median", r["gym_step_s_median"], "s", "-", None,
                        hps(r["gym_step_simulated_h_mean"], r["gym_step_s_median"])))
        rows.append(Row("the same, fastest step", r["gym_step_s_min"], "s", "-", None))
        rows.append(Row("the same, slowest step", r["gym_step_s_max"], "s", "-", None))

    if "jacobian_compile_s" in r:
        rows.append(Row("sensitivity Jacobians compiled on an empty cache", r["jacobian_compile_s"], "s",
                        "<= 90 s, <= 1.5 GB", r["jacobian_compile_s"] <= 90 and r["jacobian_compile_peak_gb"] <= 1.5))
    if "report_cold_s" in r:
        rows.append(Row("report over two campaigns, empty figure cache", r["report_cold_s"], "s", "<= 30 s",
                        r["report_cold_s"] <= 30))
        rows.append(Row("the same report again (figures cached)", r["report_warm_s"], "s", "<= 30 s",
                        r["report_warm_s"] <= 30))
    return rows


FDI_ROUNDS = 5  # interleaved rounds of 100 scans each (estimation.bench.run_fdi_benchmark)


def run_all(hours: float = 2.0, repeats: int = 1, compile_fresh: bool = False,
            campaigns: list[Path] | None = None) -> dict:
    """Every figure, in one process (and its children), as one JSON-able document."""
    from asm.bench import run_asm_benchmark
    from estimation.bench import run_estimation_benchmark, run_fdi_benchmark
    from tep_casadi.bench import run_benchmark

    r: dict = fresh_compile() if compile_fresh else {}  # first: the children's peak memory is a maximum
    r.update(run_benchmark(hours=hours))
    r.update(run_estimation_benchmark())
    r.update(run_fdi_benchmark(FDI_ROUNDS), fdi_rounds=FDI_ROUNDS)
    asm = run_asm_benchmark()
    r.update(validation_ms=asm.validation_ms, validation_in_episode_ms=asm.validation_in_episode_ms,
             summary_ms=asm.summary_ms)
    r.update(episode_times(repeats))
    r.update(labelling_times())
    if importlib.util.find_spec("mcp") is not None:  # the mcp extra
        r.update(mcp_overhead_times())
    if importlib.util.find_spec("gymnasium") is not None:  # the gymnasium extra
        r.update(gym_step_times())
    r["startup_s"] = round(startup_s(), 3)
    r["simulate_open_loop_2h_wall_s"] = simulate_wall_s(2.0, "open")
    r["simulate_closed_loop_48h_wall_s"] = simulate_wall_s(48.0, "reference")
    r["tep_studio_published_h_per_s"] = STUDIO_H_PER_S
    if campaigns:
        r.update(report_times(campaigns))
    r["rows"] = [asdict(row) for row in _rows(r)]
    return r
