"""The sweep on Ray: a Ray Tune experiment whose trials are offline-simulator runs.

- Ray: a local instance started and stopped here (loopback, dashboard off, usage statistics
  off, one worker per core or --workers), or an existing `ray start` cluster (--address).
- First the no-control reference run of every case, as Ray tasks (the interface ratios need
  them); saved in DIR/references.json for --resume.
- Then Ray Tune: one trial = one settings point (grid: tune.grid_search; random: Tune's
  BasicVariantGenerator sampling with the sweep's seed; optuna: OptunaSearch's TPE), each trial
  runs every case through exo_rt.sim.batch.run and reports its score (exo_rt.sweep.scoring).
  Trials take one CPU each, so Ray spreads them over every node's cores.
- As each trial finishes the driver appends its rows to DIR/trials.jsonl and prints progress
  (trials done, best so far, ETA). Ctrl+C stops Tune (its own SIGINT handling), the finished
  trials stay, and `--resume` restores the experiment (Tuner.restore) from DIR/tune.
"""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, TextIO


from exo_rt.sim.batch import RunSpec, default_workers, reference_spec, run
from exo_rt.sweep.scoring import score_trial
from exo_rt.sweep.spec import SweepError, SweepSpec, apply_settings

__all__ = ["RayHandle", "start_ray", "run_sweep", "SweepRun", "trial_rows", "TRIALS_JSONL",
           "EXPERIMENT"]

TRIALS_JSONL = "trials.jsonl"
EXPERIMENT = "tune"
STATE = "sweep-state.json"
#: how long the local head may take to listen (measured 32 s at load average 25 on 2 cores)
HEAD_START_S = 240.0
HEAD_ATTEMPTS = 3


# ---- Ray --------------------------------------------------------------------------------------

@dataclass
class RayHandle:
    local: bool
    address: str | None
    nodes: int
    cpus: float
    head: Any = None  # the local `ray start --head --block` process

    def stop(self) -> None:
        import ray

        ray.shutdown()  # a cluster given by --address is only disconnected
        if self.head is not None:
            _stop_head(self.head)
            self.head = None


def _quiet_ray_env() -> None:
    # Before Ray is imported: no usage report, no Tune progress tables, no TensorBoard/CSV
    # loggers in the trial folders (the sweep writes its own table).
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")


def _check_reachable(address: str) -> None:
    """An --address must be host:port of a listening GCS (`ray start --head`); fail fast."""
    addr = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = addr.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise SweepError(f"--address {address!r}: expected HOST:PORT of a `ray start --head` node "
                         "(e.g. 127.0.0.1:6379)")
    try:
        with socket.create_connection((host, int(port)), timeout=3.0):
            pass
    except OSError as exc:
        raise SweepError(f"--address {address}: unreachable ({exc.strerror or exc}); start the "
                         "cluster with `ray start --head --node-ip-address 127.0.0.1 "
                         "--include-dashboard false` or leave --address out for a local Ray") from None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ray_cli() -> list[str]:
    return [sys.executable, "-c", "import sys; from ray.scripts.scripts import main; sys.exit(main())"]


def _start_head(cpus: int, log_path: Path) -> tuple[Any, str]:
    """A local head node on 127.0.0.1 as `ray start --head --block`, in its own session (the
    terminal's Ctrl+C reaches the sweep, which then stops it), its output in `log_path`. Every
    port is chosen here: with them fixed, the raylet does not wait for its agents to publish
    theirs (it gave up after about 35 s on this loaded machine), and nothing listens beyond
    loopback. Ready when `ray start` says it blocks (the node is registered)."""
    import subprocess

    gcs = _free_port()
    ports = {"--port": gcs, "--node-manager-port": _free_port(), "--object-manager-port": _free_port(),
             "--dashboard-agent-grpc-port": _free_port(), "--dashboard-agent-listen-port": _free_port(),
             "--metrics-export-port": _free_port(), "--runtime-env-agent-port": _free_port()}
    cmd = _ray_cli() + ["start", "--head", "--block", "--node-ip-address=127.0.0.1",
                        f"--num-cpus={cpus}", "--num-gpus=0", "--include-dashboard=false",
                        "--disable-usage-stats", f"--object-store-memory={200 * 1024 * 1024}",
                        *(f"{k}={v}" for k, v in ports.items())]
    with open(log_path, "w") as log:
        head = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, env=dict(os.environ))
    deadline = time.monotonic() + HEAD_START_S
    while time.monotonic() < deadline:
        if head.poll() is not None:
            tail = log_path.read_text()[-1500:]
            raise SweepError(f"the local Ray head exited during start-up (code {head.returncode}); "
                             f"{log_path}:\n{tail}")
        if "block forever" in log_path.read_text():
            return head, f"127.0.0.1:{gcs}"
        time.sleep(0.25)
    _stop_head(head)
    raise SweepError(f"the local Ray head was not up within {HEAD_START_S:.0f} s (load average "
                     f"{os.getloadavg()[0]:.1f}); {log_path}")


def _stop_head(head: Any) -> None:
    import signal
    import subprocess

    if head.poll() is None:
        head.send_signal(signal.SIGTERM)  # `ray start --block` stops the processes it started
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()


def start_ray(address: str | None = None, workers: int | None = None,
              log_dir: Path | None = None) -> RayHandle:
    """Connect to `address` or start a local Ray on 127.0.0.1 (module docstring)."""
    import logging

    if address:
        _check_reachable(address)
        if workers is not None:
            raise SweepError("--workers sizes the local Ray; a cluster's size is its nodes' --num-cpus")
    else:
        # Ray's own switch for a machine that runs no cluster: the node and the driver take the
        # loopback address and bind to it (otherwise they advertise the default route's
        # interface and listen on every interface). Read when Ray is imported.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    _quiet_ray_env()
    import ray

    head = None
    if not address:
        n = default_workers() if workers is None else int(workers)
        if n < 1:
            raise SweepError(f"--workers must be >= 1, got {workers}")
        folder = Path(log_dir) if log_dir is not None else Path(tempfile.gettempdir())
        for attempt in range(1, HEAD_ATTEMPTS + 1):
            try:
                head, target = _start_head(n, folder / "ray-head.log")
                break
            except SweepError:
                # Ray's raylet gives its Python agents a fixed ~30 s to come up, which a loaded
                # 2-core machine can miss (seen at load average 20): start afresh.
                if attempt == HEAD_ATTEMPTS:
                    raise
    else:
        target = address
    try:
        ray.init(address=target, log_to_driver=False, logging_level=logging.ERROR)
    except Exception as exc:  # noqa: BLE001 - Ray raises several kinds for a bad cluster
        if head is not None:
            _stop_head(head)
            raise SweepError(f"could not connect to the local Ray head at {target}: {exc}") from None
        raise SweepError(f"--address {target}: cannot join the Ray cluster: {exc}") from None
    nodes = [nd for nd in ray.nodes() if nd.get("Alive")]
    cpus = float(ray.cluster_resources().get("CPU", 0.0))
    return RayHandle(head is not None, address, len(nodes), cpus, head)


# ---- one trial (runs in a Ray worker) ----------------------------------------------------------

def _point(config: Mapping[str, Any], spec: SweepSpec) -> dict[str, Any]:
    return {s.key: config[f"p{i}"] for i, s in enumerate(spec.settings)}


def _run_spec(spec: SweepSpec, point: Mapping[str, Any], case: Any, reference: Any) -> RunSpec:
    doc = spec.config_for(point)
    if doc is not None:
        return RunSpec(spec.scenario, case, config=doc, config_dir=str(spec.base_path.parent),
                       seconds=spec.seconds, settle_seconds=spec.settle_seconds, reference=reference)
    ctl = apply_settings({"controller": {}}, spec.settings, point, len(spec.joint_names))["controller"]
    law = ctl.pop("law", None)
    return RunSpec(spec.scenario, case, law=law, controller=ctl, seconds=spec.seconds,
                   settle_seconds=spec.settle_seconds, reference=reference)


def _case_fields(case: Any) -> dict[str, Any]:
    u, ld = case.user, case.load
    return {"user": case.user_name, "user_height": u.height if u else math.nan,
            "user_mass": u.mass if u else math.nan, "load": case.load_name,
            "load_mass": ld.p[0] if ld else math.nan,
            "load_change_at": ld.change_at if ld and ld.change_at is not None else math.nan,
            "speed_scale": case.speed_scale, "seed": case.seed}


def trial_rows(spec: SweepSpec, point: Mapping[str, Any], references: Mapping[str, Any],
               node: Mapping[str, Any] | None = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every case of one settings point: (rows, score). Used by the Ray trial and in-process."""
    rows = []
    for case in spec.cases:
        o = run(_run_spec(spec, point, case, references.get(case.key)))
        row: dict[str, Any] = {**{f"setting:{k}": v for k, v in point.items()}, **_case_fields(case),
                               "law": o.law, **o.metrics, "wall_seconds": o.wall_seconds,
                               "sim_wall_seconds": o.sim_wall_seconds, "host": o.host, "pid": o.pid,
                               "error": o.error or ""}
        if node:
            row.update(node)
        rows.append(row)
    return rows, dict(score_trial(rows, spec.objective, spec.constraints))


def _trainable(config: dict[str, Any], spec: SweepSpec, references: dict[str, Any]) -> None:
    import ray
    from ray import tune

    t0 = time.perf_counter()
    point = _point(config, spec)
    node = {"node_id": ray.get_runtime_context().get_node_id(),
            "node_ip": ray.util.get_node_ip_address()}
    rows, score = trial_rows(spec, point, references, node)
    tune.report({**score, "rows": json.dumps(rows, default=_json_default), **node,
                 "trial_wall_seconds": time.perf_counter() - t0})


def _json_default(x: Any) -> Any:
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


# ---- the search ------------------------------------------------------------------------------

def _param_space(spec: SweepSpec) -> dict[str, Any]:
    from ray import tune

    space: dict[str, Any] = {}
    for i, s in enumerate(spec.settings):
        name = f"p{i}"
        if spec.search == "grid":
            space[name] = tune.grid_search(list(s.grid()))
        elif s.values is not None:
            space[name] = tune.choice(list(s.values))
        elif s.kind == "int":
            lo, hi = int(s.low), int(s.high) + 1
            space[name] = tune.lograndint(lo, hi) if s.log else tune.randint(lo, hi)
        else:
            space[name] = tune.loguniform(s.low, s.high) if s.log else tune.uniform(s.low, s.high)
    return space


def _search_alg(spec: SweepSpec) -> Any:
    if spec.search == "optuna":
        try:
            import optuna
            from ray.tune.search.optuna import OptunaSearch
        except ImportError:
            raise SweepError(f"{spec.path}: sweep.search = 'optuna' needs the optuna package "
                             "(pip install optuna); grid and random need nothing more") from None
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        return OptunaSearch(sampler=optuna.samplers.TPESampler(seed=spec.seed))
    from ray.tune.search import BasicVariantGenerator

    return BasicVariantGenerator(random_state=spec.seed)


class _Progress:
    """Driver-side Tune callback: rows to trials.jsonl at once, one progress line per trial."""

    def __init__(self, spec: SweepSpec, out: Path, done_before: int, stream: TextIO | None) -> None:
        self.spec, self.out, self.stream = spec, out, stream
        self.done = done_before
        self.started = time.perf_counter()
        self.new = 0
        self.best: tuple[float, str] | None = None
        sign = 1.0 if spec.objective.goal == "min" else -1.0
        for rec in _read_jsonl(out / TRIALS_JSONL):
            cand = (sign * rec["score"], rec["trial_id"])
            self.best = cand if self.best is None or cand < self.best else self.best
        self.sign = sign

    def on_result(self, trial_id: str, config: Mapping[str, Any], result: Mapping[str, Any]) -> None:
        rows = json.loads(result["rows"])
        point = _point(config, self.spec)
        rec = {"trial_id": trial_id, "point": point, "rows": rows,
               **{k: result[k] for k in ("score", "objective_worst", "feasible", "violation",
                                         "violated", "node_id", "node_ip", "trial_wall_seconds")}}
        with open(self.out / TRIALS_JSONL, "a") as fh:
            fh.write(json.dumps(rec, default=_json_default) + "\n")
        self.done += 1
        self.new += 1
        cand = (self.sign * rec["score"], trial_id)
        if self.best is None or cand < self.best:
            self.best = cand
            self.best_text = (f"{self.spec.objective.metric} {rec['objective_worst']:.4g} "
                              f"({'feasible' if rec['feasible'] else 'infeasible'}) at "
                              + ", ".join(f"{k}={_fmt(v)}" for k, v in point.items()))
        if self.stream is not None:
            total = self.spec.n_trials
            el = time.perf_counter() - self.started
            eta = el / self.new * max(0, total - self.done)
            self.stream.write(f"sweep: {self.done}/{total} trials, best {getattr(self, 'best_text', '-')}, "
                              f"elapsed {el:.0f} s, ETA {eta:.0f} s\n")
            self.stream.flush()


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Finished trials, the last record of a trial id winning (a trial re-run after an
    interrupt that fell between its report and its end)."""
    if not path.is_file():
        return []
    by: dict[str, dict[str, Any]] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill: that trial runs again on --resume
            by[rec["trial_id"]] = rec
    return list(by.values())


@dataclass
class SweepRun:
    records: list[dict[str, Any]]
    interrupted: bool
    nodes: int
    wall_seconds: float
    references: dict[str, Any]


def _references(spec: SweepSpec, out: Path, stream: TextIO | None) -> dict[str, Any]:
    """The no-control run of every case (as Ray tasks), kept in DIR/references.json."""
    path = out / "references.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved.get("digest") == spec.digest:
            return saved["references"]
    import ray

    remote = ray.remote(num_cpus=1)(run)
    specs = [reference_spec(_run_spec(spec, {}, case, None)) for case in spec.cases]
    if stream is not None:
        stream.write(f"sweep: {len(specs)} no-control reference run(s) ...\n")
    outs = ray.get([remote.remote(s) for s in specs])
    refs = {}
    for o in outs:
        if o.error:
            raise SweepError(f"reference (no-control) run of case {o.case.key} failed: {o.error}")
        refs[o.case.key] = o.metrics
    path.write_text(json.dumps({"digest": spec.digest, "references": refs}, default=_json_default))
    return refs


def run_sweep(spec: SweepSpec, out: Path, *, address: str | None = None, workers: int | None = None,
              resume: bool = False, stream: TextIO | None = sys.stderr) -> SweepRun:
    """The whole search (module docstring); returns the finished trials' records."""
    out.mkdir(parents=True, exist_ok=True)
    state = out / STATE
    exp = out / EXPERIMENT
    if resume:
        if not state.is_file():
            raise SweepError(f"--resume: {out} holds no sweep to continue ({STATE} missing)")
        saved = json.loads(state.read_text())
        if saved.get("digest") != spec.digest:
            raise SweepError(f"--resume: the sweep file changed since {out} was started "
                             f"({saved.get('sweep')}); resume with the same file or use a new --out")
    elif state.is_file() or (out / TRIALS_JSONL).is_file():
        raise SweepError(f"--out {out}: holds a sweep already; --resume continues it, or choose a new directory")
    state.write_text(json.dumps({"digest": spec.digest, "sweep": str(spec.path)}))
    (out / "sweep.toml").write_text(spec.text)

    t0 = time.perf_counter()
    handle = start_ray(address, workers, out)
    try:
        if stream is not None:
            where = f"cluster {address}" if address else "local Ray on 127.0.0.1"
            stream.write(f"sweep: {spec.n_trials} trial(s) x {len(spec.cases)} case(s), {spec.search} "
                         f"search, {where}: {handle.nodes} node(s), {handle.cpus:g} CPU(s)\n")
        refs = _references(spec, out, stream)
        interrupted = _tune(spec, out, refs, exp, resume and exp.is_dir(), stream)
    finally:
        handle.stop()
    records = _read_jsonl(out / TRIALS_JSONL)
    if len(records) < spec.n_trials:
        interrupted = True
    return SweepRun(records, interrupted, handle.nodes, time.perf_counter() - t0, refs)


def _tune(spec: SweepSpec, out: Path, refs: dict[str, Any], exp: Path, restore: bool,
          stream: TextIO | None) -> bool:
    from ray import tune

    from exo_rt.sweep import _callback

    done_before = len(_read_jsonl(out / TRIALS_JSONL))
    _callback.ACTIVE = _Progress(spec, out, done_before, stream)
    trainable = tune.with_resources(tune.with_parameters(_trainable, spec=spec, references=refs),
                                    {"cpu": 1})
    if restore:
        tuner = tune.Tuner.restore(str(exp), trainable, resume_unfinished=True, resume_errored=True)
    else:
        tuner = tune.Tuner(
            trainable, param_space=_param_space(spec),
            tune_config=tune.TuneConfig(metric="score", mode=spec.objective.goal,
                                        search_alg=_search_alg(spec),
                                        num_samples=spec.samples,
                                        max_concurrent_trials=spec.max_concurrent or None,
                                        # one worker process runs trial after trial: imports,
                                        # the parsed base config and the robot model are reused
                                        reuse_actors=True),
            run_config=tune.RunConfig(name=EXPERIMENT, storage_path=str(out.resolve()), verbose=0,
                                      callbacks=[_callback.ProgressCallback()],
                                      failure_config=tune.FailureConfig(max_failures=0)))
    try:
        grid = tuner.fit()
    except KeyboardInterrupt:
        return True
    finally:
        _callback.ACTIVE = None
    errors = [r.error for r in grid if r.error is not None]
    if errors and stream is not None:
        stream.write(f"sweep: {len(errors)} trial(s) raised: {errors[0]}\n")
    return False
