"""Running a sweep: this process's share of an Optuna study, ``--workers`` trials at a time, each one a fit
subprocess. Any number of processes share the study through its storage; trials.json and the leaderboard list
the whole study."""
from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import optuna
import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import write_json, write_text
from manipred.training.sweep.check import check_trials
from manipred.training.sweep.leaderboard import write_leaderboard
from manipred.training.sweep.pruning import ENV, PRUNED_FILE
from manipred.training.sweep.spec import MAIN_METRICS, default_goal, load_spec
from manipred.training.sweep.study import open_study, suggest
from manipred.training.sweep.trial import (Trial, check_overrides, load_config, now, short_names, trial_command,
                                           trial_id, write_params)

FINISHED = ("done", "pruned")
TrialState = optuna.trial.TrialState


def _counting(study) -> list:
    """The study's trials that count towards ``n_trials``: not a retried failure, not a draw past ``n_trials``."""
    frozen = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of") for t in frozen}
    return [t for t in frozen if t.user_attrs.get("status") != "surplus" and t.number not in retried]


def study_trials(study) -> list[Trial]:
    """Every trial of the study that counts, by number."""
    out = []
    for ft in _counting(study):
        if isinstance(ft.user_attrs.get("record"), dict):
            t = Trial.from_record(ft.user_attrs["record"])
            if ft.state.name == "RUNNING":
                t.status = "running"
            elif ft.state.name == "FAIL" and t.status in ("pending", "running"):
                t.status = "failed"  # its worker died before recording why
            out.append(t)
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError, TypeError):
        pass
    return True


def _error_line(log: Path, start: int) -> str:
    with open(log, "rb") as f:
        f.seek(start)
        lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
    errs = [ln[len("manipred: error:"):].strip() for ln in lines if ln.startswith("manipred: error:")]
    return errs[-1] if errs else lines[-1] if lines else "exited without output"


class Sweep:
    """One process's share of a study: asks for trials, runs them, tells their outcome, keeps DIR current."""

    def __init__(self, study, spec, name: str, url: str, out: Path, base: Path, base_cfg: dict, crossval: bool,
                 overrides: list[str], metric: str, workers: int) -> None:
        self.study, self.spec, self.name, self.url, self.out = study, spec, name, url, out
        self.base, self.base_cfg, self.crossval, self.overrides = base, base_cfg, crossval, overrides
        self.metric, self.workers = metric, workers
        self.keys = [p.key for p in spec.params if p.varies]
        self.shown = short_names(self.keys)
        self.lock, self.procs, self.stopping = threading.RLock(), set(), False  # re-entered by interrupt() on a signal
        self.state = {"name": name, "method": spec.method, "n_trials": spec.n_trials, "metric": metric,
                      "goal": spec.goal, "storage": url, "base": str(base), "crossval": crossval,
                      "overrides": overrides}

    def counted(self, upto: float = float("inf"), waiting: bool = True) -> int:
        return sum(1 for t in _counting(self.study) if t.number <= upto and (waiting or t.state.name != "WAITING"))

    def retry_failed(self) -> int:
        """Enqueue each failed or interrupted trial's values again, once; the retry takes its place in the
        ``n_trials`` count. A running trial whose worker on this machine is gone was killed: it failed."""
        for ft in self.study.get_trials(deepcopy=False):
            worker = ft.user_attrs.get("worker")
            if ft.state.name == "RUNNING" and worker and worker[0] == socket.gethostname() and not _alive(worker[1]):
                self.study.tell(ft.number, state=TrialState.FAIL)
        failed = [ft for ft in _counting(self.study) if ft.state.name == "FAIL"]
        for ft in failed:
            self.study.enqueue_trial(ft.params, user_attrs={"retry_of": ft.number})
        return len(failed)

    def next_trial(self):
        """The next Optuna trial and its :class:`Trial`, or None once ``n_trials`` are taken by all workers."""
        with self.lock:  # asks in turn: two threads must not pop the same enqueued retry
            if self.stopping or self.counted(waiting=False) >= self.spec.n_trials:
                return None  # an enqueued retry is still asked for: it takes a failed trial's place
            trial = self.study.ask()
            if self.counted(trial.number) > self.spec.n_trials:  # numbers are unique: the first n_trials run
                trial.set_user_attr("status", "surplus")
                self.study.tell(trial, state=TrialState.FAIL)
                return None
            trial.set_user_attr("worker", [socket.gethostname(), os.getpid()])
            params = suggest(trial, self.spec)
        tid = trial_id(params, self.shown, trial.number)
        t = Trial(tid, params, self.out / "trials" / tid, number=trial.number)
        t.command = trial_command(self.base, t.dir / "sweep_params.yaml", t.dir, self.crossval, self.overrides)
        trial.set_user_attr("record", t.record())
        return trial, t

    def work(self) -> None:
        while (nxt := self.next_trial()) is not None:
            trial, t = nxt
            write_params(t.dir / "sweep_params.yaml", self.base_cfg, t.params, pruning=self.pruning(t.dir))
            self.run(t)
            trial.set_user_attr("record", t.record())
            if t.status == "done":
                self.study.tell(trial, t.metric)
            else:
                self.study.tell(trial, state=TrialState.PRUNED if t.status == "pruned" else TrialState.FAIL)
            self.report(t)

    def pruning(self, trial_dir: Path) -> dict | None:
        pr = self.spec.pruner
        if pr is None:
            return None
        # the pruner compares intermediate values the study's way: a value that goes the other way is negated
        return {"class_path": "manipred.training.sweep.pruning.OptunaPruning",
                "init_args": {"monitor": pr["monitor"], "negate": default_goal(pr["monitor"]) != self.spec.goal,
                              "n_startup_trials": pr["n_startup_trials"], "n_warmup_steps": pr["n_warmup_steps"],
                              "trial_dir": str(trial_dir)}}

    def env(self, t: Trial) -> dict:
        env = dict(os.environ)
        for k, v in (("WANDB_MODE", "offline"), ("WANDB_RUN_GROUP", self.name), ("WANDB_NAME", t.id),
                     ("PYTHONUNBUFFERED", "1")):
            env.setdefault(k, v)
        if self.workers > 1:
            env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // self.workers)))
        env.update(dict(zip(ENV, (self.url, self.name, str(t.number)))))  # for the pruning callback
        env.update(MANIPRED_SWEEP=self.name, MANIPRED_TRIAL_ID=t.id, MANIPRED_TRIAL_DIR=str(t.dir))
        return env

    def run(self, t: Trial) -> None:
        log = t.dir / "log.txt"
        t.started, t0 = now(), time.monotonic()
        with open(log, "ab") as f:
            start = f.tell()
            f.write(f"=== {t.started} {shlex.join(t.command)}\n".encode())
            f.flush()
            with self.lock:
                if self.stopping:
                    t.status = "interrupted"
                    return
                p = subprocess.Popen(t.command, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=self.env(t))
                self.procs.add(p)
            try:
                t.returncode = p.wait()
            finally:
                with self.lock:
                    self.procs.discard(p)
        t.finished, t.seconds = now(), round(time.monotonic() - t0, 1)
        if t.returncode == 0 and t.read_metrics(self.metric):
            t.status, t.error = ("pruned" if (t.dir / PRUNED_FILE).is_file() else "done"), None
            if t.metric is None:  # nothing to rank it by
                t.status, t.error = "failed", f"{self.metric} not in metrics.json"
        elif self.stopping:
            t.status, t.error = "interrupted", "interrupted"
        else:
            t.status = "failed"
            t.error = _error_line(log, start) if t.returncode != 0 else "finished without metrics.json"

    def interrupt(self, *_) -> None:
        """SIGINT/SIGTERM: stop, then interrupt the sweep."""
        self.stop()
        raise KeyboardInterrupt

    def stop(self) -> None:
        """Stop every trial this process runs; their trials are recorded as interrupted."""
        with self.lock:
            self.stopping, procs = True, list(self.procs)
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()

    def save(self) -> list[Trial]:
        trials = study_trials(self.study)
        with self.lock:
            write_json(self.out / "trials.json", {"sweep": self.state, "trials": [t.record() for t in trials]})
            self.table = write_leaderboard(self.out, trials, self.keys, self.metric, self.spec.goal)
        return trials

    def report(self, t: Trial) -> None:
        n = sum(x.status in FINISHED for x in self.save())
        if t.status in FINISHED:
            shown = [f"{k}={t.metrics[k]:.3f}" for k in dict.fromkeys([self.metric, *MAIN_METRICS]) if k in t.metrics]
            print(f"[{n}/{self.spec.n_trials}] {t.id}: {t.status} in {t.seconds:.0f}s "
                  + (" ".join(shown) or f"({self.metric} not in metrics.json)"), flush=True)
        else:
            print(f"[{n}/{self.spec.n_trials}] {t.id}: {t.status}: {t.error} (log: {t.dir / 'log.txt'})", flush=True)


def run_sweep(base: str | Path, sweep: str | Path, out: str | Path | None = None, workers: int = 1,
              metric: str | None = None, mode: str | None = None, crossval: bool = False,
              dry_run: bool = False, top: int = 5, prepare: bool | None = None,
              overrides: list[str] | None = None, storage: str | None = None) -> list[Trial]:
    """Run this process's share of the study of ``sweep`` over ``base`` (``dry_run``: check every parameter's
    values with fit's parser and print the plan). ``overrides``: fit's ``--key=value`` options for every
    trial; ``storage``: an Optuna storage URL that every worker of the study is given."""
    base, sweep = Path(base), Path(sweep)
    spec, overrides = load_spec(sweep), list(overrides or [])
    check_overrides(overrides, [p.key for p in spec.params])
    base_cfg = load_config(base)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    metric = metric or spec.metric
    goal = {"max": "maximize", "min": "minimize", None: None}[mode]
    spec.goal = goal or (spec.goal if metric == spec.metric else default_goal(metric))
    out = Path(out) if out else Path("runs") / "sweeps" / sweep.stem
    name = spec.name or out.resolve().name
    url = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    pruner = "none" if spec.pruner is None else f"median on {spec.pruner['monitor']}"
    checked = check_trials(base, base_cfg, spec, overrides)  # before any trial: one line naming the parameter
    head = (f"sweep {name}: {spec.method}, {spec.n_trials} trial(s), metric {metric} ({spec.goal}), pruner "
            f"{pruner}, storage {url} -> {out}")
    if dry_run:
        example = out / "trials" / "<trial>"
        print(f"{head}\nchecked {checked} trial config(s) (every value of every parameter) with fit's parser: OK")
        print("each trial runs: " + shlex.join(trial_command(base, example / "sweep_params.yaml", example,
                                                           crossval, overrides)))
        return []
    _claim_dir(out, base, base_cfg, sweep, overrides)
    sw = Sweep(open_study(spec, name, url), spec, name, url, out, base, base_cfg, crossval, overrides, metric,
               workers)
    retried = sw.retry_failed()
    before = sum(t.status in FINISHED for t in study_trials(sw.study))
    print(head + f"; {before} finished before" + (f", {retried} failed trial(s) to retry" if retried else ""),
          flush=True)
    main_thread = threading.current_thread() is threading.main_thread()
    old = [(s, signal.signal(s, sw.interrupt)) for s in (signal.SIGINT, signal.SIGTERM)] if main_thread else []
    try:
        if prepare if prepare is not None else workers > 1:
            _prepare(base, out)
        with ThreadPoolExecutor(max_workers=workers) as pool:  # the main thread waits, to take the signals
            futures = [pool.submit(sw.work) for _ in range(workers)]
            try:
                for fut in futures:
                    fut.result()
            except BaseException:
                sw.stop()
                raise
    finally:
        for s, handler in old:
            signal.signal(s, handler)
        trials = sw.save()
    failed = [t for t in trials if t.status not in (*FINISHED, "running")]
    print(f"leaderboard ({metric}, {spec.goal}, {len(trials)} trial(s) of study {name}): {out / 'leaderboard.md'}")
    print("\n".join(sw.table[:2 + max(0, top)]))
    if failed:
        print(f"{len(failed)} of {len(trials)} trial(s) failed: see {out / 'trials.json'}; "
              f"the same command retries them")
    return trials


def _claim_dir(out: Path, base: Path, base_cfg: dict, sweep: Path, overrides: list[str]) -> None:
    """DIR's trials are reused only with the same base config and fit options."""
    try:
        before_opts = json.loads((out / "trials.json").read_text())["sweep"].get("overrides", [])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
        before_opts = None
    if before_opts is not None and before_opts != overrides:
        raise ConfigError(f"{out}: swept before with other fit options ({' '.join(before_opts) or 'none'}; now "
                          f"{' '.join(overrides) or 'none'}); use another --out or the same options")
    saved = out / "base.yaml"
    if saved.is_file():
        try:
            before = yaml.safe_load(saved.read_text())
        except yaml.YAMLError:
            before = None
        if before != base_cfg:
            raise ConfigError(f"{out}: swept before with a different base config ({saved}); "
                              f"use another --out or remove {saved} to reuse the trials anyway")
    out.mkdir(parents=True, exist_ok=True)
    write_text(saved, base.read_text())
    write_text(out / "sweep.yaml", sweep.read_text())


def _prepare(base: Path, out: Path) -> None:
    """Generate/track/cache the base config's data once, so parallel trials do not all do it at once."""
    log = out / "prepare.log"
    with open(log, "ab") as f:
        f.write(f"=== {now()} extract --config {base}\n".encode())
        f.flush()
        rc = subprocess.call([sys.executable, "-m", "manipred.apps.cli", "extract", "--config", str(base)],
                             stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    if rc != 0:
        print(f"note: preparing the data once failed (see {log}); each trial prepares its own")
