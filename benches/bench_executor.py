"""Benchmark of the executor's overhead: the same 4 short trainings and one evaluation run
serially, on the local process pool and on a local Ray instance, and (``--nodes``) on a Ray
cluster of one, then two, worker nodes of one CPU each started on this machine.

Per backend: its start-up (the pool's processes start with their first tasks, so its start-up
is inside the trainings' wall time), the wall time of the 4 trainings and of the evaluation,
and two costs per task: the executor's own, (start-up + wall - packed) / tasks, where packed is
the backend's own task times (each measured inside its task) packed on its slots (the bound
max(sum / slots, longest)); and the contention, (sum of its task times - sum of the serial
ones) / tasks: what a task loses to the others running beside it on the same cores (on a
machine with a core per task, none). The
trainings are the demo-sized RL* (``rl_star_quick``) on the fake env with a small budget, so
they are short and their overhead shows; as a share of a real training the overhead per task is
divided by the RL* training time of ``--real-training-s`` (18 min on the project's 2-core
machine). Prints a table and, as its last line, one JSON object.

    .venv/bin/python benches/bench_executor.py [--budget 200] [--trials 20] [--slots 2] [--nodes]
        [--startup-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

REAL_TRAINING_S = 18 * 60  # one RL* training on the project's 2-core machine (README)
TRAININGS = 4


def bench_config(budget: int):
    """The demo-sized RL* on the fake env, ``budget`` RL attempts, no TensorBoard."""
    from tactinsert.training import get_config

    cfg = get_config("rl_star_quick")
    return dataclasses.replace(
        cfg,
        budget=budget,
        env=dataclasses.replace(cfg.env, backend="fake"),
        run=dataclasses.replace(cfg.run, tensorboard=False),
    )


def timed_task(fn, *args):
    """``fn(*args)`` and its own wall time (s), as an executor task."""
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def first_tasks_s(executor) -> float:
    """The time until one trivial task per slot has come back from a fresh executor: its
    processes' start (the pool starts them with the first tasks, Ray its workers)."""
    from tactinsert.execution.backends import as_completed

    t0 = time.perf_counter()
    list(as_completed(executor, [executor.submit(pow, k, 2) for k in range(executor.slots)]))
    return time.perf_counter() - t0


def startup(slots: int) -> dict:
    """Start-up of each backend: making it, then its first trivial tasks."""
    from tactinsert.execution import ProcessExecutor, RayExecutor, SerialExecutor

    out = {}
    for kind, make in (
        ("serial", SerialExecutor),
        ("process", lambda: ProcessExecutor(slots)),
        ("ray", lambda: RayExecutor(num_cpus=slots)),
    ):
        t0 = time.perf_counter()
        with make() as ex:
            made = time.perf_counter() - t0
            first = first_tasks_s(ex)
        out[kind] = {
            "make_s": made,
            "first_tasks_s": first,
            "close_s": time.perf_counter() - t0 - made - first,
        }
    return out


def run_backend(executor, root: Path, cfg, trials: int) -> dict:
    """The 4 trainings, then the evaluation of the first, on ``executor``."""
    from tactinsert.evaluation import runner as ev
    from tactinsert.evaluation.protocol import EvalConfig
    from tactinsert.execution.backends import Resources, as_completed
    from tactinsert.execution.tasks import train_run

    t0 = time.perf_counter()
    futs = [
        executor.submit(
            timed_task, train_run, cfg, str(root / f"run{k}"), k, resources=Resources(cpus=1)
        )
        for k in range(TRAININGS)
    ]
    task_s = [f.result()[1] for f in as_completed(executor, futs)]
    train_wall = time.perf_counter() - t0
    policy, _, _ = ev.load_any(root / "run0")
    ecfg = EvalConfig(objects=("cylinder", "cuboid"), trials=trials, seed=0)
    t0 = time.perf_counter()
    if executor.kind == "serial":
        res = ev.evaluate(policy, ecfg, env_factory=ev.make_fake_env, progress=False)
    else:
        res = ev.evaluate(
            policy, ecfg, env_factory=ev.make_fake_env, progress=False, executor=executor
        )
    eval_wall = time.perf_counter() - t0
    return {
        "kind": executor.kind,
        "slots": executor.slots,
        "startup_s": executor.startup_s,
        "train_wall_s": train_wall,
        "train_task_s": sorted(task_s),
        "eval_wall_s": eval_wall,
        "eval_success": 100.0 * sum(t.success for t in res.trials) / len(res.trials),
    }


def ideal(task_s: list[float], slots: int) -> float:
    """A lower bound of the makespan of ``task_s`` on ``slots`` slots."""
    return max(sum(task_s) / slots, max(task_s))


def scaling(root: Path, cfg, trials: int) -> dict:
    """The trainings and the evaluation on a cluster whose head has no CPU, with one and then
    two worker nodes of one CPU each (all on this machine)."""
    import ray

    from tactinsert.execution import RayExecutor
    from tactinsert.execution.local_cluster import free_port, start_node, stop_node

    port = free_port()
    address = f"127.0.0.1:{port}"
    temp = tempfile.mkdtemp(prefix="rb", dir="/tmp")
    nodes = [
        start_node(
            [
                "--head",
                "--node-ip-address=127.0.0.1",
                f"--port={port}",
                "--num-cpus=0",
                "--include-dashboard=false",
                f"--temp-dir={temp}",
            ]
        )
    ]
    out = {}
    try:
        for n in (1, 2):
            nodes.append(
                start_node([f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1"])
            )
            t0 = time.monotonic()
            while True:
                try:
                    ray.init(address=address, logging_level="WARNING")
                    if ray.cluster_resources().get("CPU", 0) == n:
                        break
                    ray.shutdown()
                except Exception:  # the head is not up yet
                    pass
                if time.monotonic() - t0 > 120:
                    raise RuntimeError(f"the cluster did not reach {n} worker nodes")
                time.sleep(0.5)
            ray.shutdown()
            with RayExecutor(address=address) as ex:
                r = run_backend(ex, root / f"nodes{n}", cfg, trials)
            out[f"{n}_nodes"] = {k: r[k] for k in ("train_wall_s", "eval_wall_s")}
    finally:
        for p in reversed(nodes):
            stop_node(p)
        shutil.rmtree(temp, ignore_errors=True)
    return out


def main() -> None:
    """Run the benchmark and print the table and the JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=int, default=200, help="RL attempts per training")
    ap.add_argument("--trials", type=int, default=20, help="evaluation trials per object")
    ap.add_argument("--slots", type=int, default=2, help="pool processes and Ray CPUs")
    ap.add_argument("--nodes", action="store_true", help="also: 1 vs 2 local worker nodes")
    ap.add_argument("--real-training-s", type=float, default=REAL_TRAINING_S)
    ap.add_argument("--startup-only", action="store_true", help="only each backend's start-up")
    args = ap.parse_args()
    if args.startup_only:
        res = startup(args.slots)
        for kind, r in res.items():
            print(
                f"{kind:<8} make {r['make_s']:6.2f} s, first {args.slots} tasks {r['first_tasks_s']:6.2f} s, close {r['close_s']:6.2f} s"
            )
        print(json.dumps({k: {a: round(b, 4) for a, b in v.items()} for k, v in res.items()}))
        return

    import torch

    from tactinsert.execution import ProcessExecutor, RayExecutor, SerialExecutor

    torch.set_num_threads(1)
    cfg = bench_config(args.budget)
    root = Path(tempfile.mkdtemp(prefix="bench_executor_"))
    res: dict = {}
    try:
        with SerialExecutor() as ex:
            res["serial"] = run_backend(ex, root / "serial", cfg, args.trials)
        with ProcessExecutor(args.slots) as ex:
            res["process"] = run_backend(ex, root / "process", cfg, args.trials)
        t0 = time.perf_counter()
        with RayExecutor(num_cpus=args.slots) as ex:
            res["ray"] = run_backend(ex, root / "ray", cfg, args.trials)
        res["ray"]["shutdown_s"] = (
            time.perf_counter()
            - t0
            - sum(res["ray"][k] for k in ("startup_s", "train_wall_s", "eval_wall_s"))
        )
        if args.nodes:
            res["scaling"] = scaling(root / "scaling", cfg, args.trials)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    serial_tasks = res["serial"]["train_task_s"]
    n_eval_chunks = 2 * 4 * args.slots  # about 4 chunks per slot and object
    print(
        f"executor overhead: {TRAININGS} trainings of {args.budget} RL attempts (fake env), "
        f"an evaluation of 2 x {args.trials} trials; {args.slots} slots; load "
        f"{os.getloadavg()[0]:.2f}"
    )
    print(f"{'backend':<9} {'start s':>8} {'train s':>8} {'packed s':>8} {'exec/task s':>11} "
          f"{'% of RL*':>8} {'contention/task s':>17} {'eval s':>7}")  # fmt: skip
    for kind in ("serial", "process", "ray"):
        r = res[kind]
        own = r["train_task_s"]
        packed = ideal(own, r["slots"] if kind != "serial" else 1)
        r["packed_train_s"] = packed
        r["overhead_per_task_s"] = (r["startup_s"] + r["train_wall_s"] - packed) / TRAININGS
        r["overhead_pct_of_real_training"] = 100.0 * r["overhead_per_task_s"] / args.real_training_s
        r["contention_per_task_s"] = (sum(own) - sum(serial_tasks)) / TRAININGS
        print(
            f"{kind:<9} {r['startup_s']:8.2f} {r['train_wall_s']:8.2f} {packed:8.2f} "
            f"{r['overhead_per_task_s']:11.2f} {r['overhead_pct_of_real_training']:8.3f} "
            f"{r['contention_per_task_s']:17.2f} {r['eval_wall_s']:7.2f}"
        )
    if "scaling" in res:
        s = res["scaling"]
        print(
            f"Ray, head without CPUs: 1 worker node {s['1_nodes']['train_wall_s']:.1f} s train, "
            f"{s['1_nodes']['eval_wall_s']:.1f} s eval; 2 worker nodes "
            f"{s['2_nodes']['train_wall_s']:.1f} s train, {s['2_nodes']['eval_wall_s']:.1f} s eval"
        )
    res["eval_chunks_approx"] = n_eval_chunks
    res["budget"], res["trials"], res["slots"] = args.budget, args.trials, args.slots
    res["load_avg_1min"] = os.getloadavg()[0]

    def rounded(v):
        if isinstance(v, float):
            return round(v, 4)
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    print(json.dumps(rounded(res)))


if __name__ == "__main__":
    main()
