"""Running a sweep: an Optuna study asked for trials and told their outcome, each trial a fit subprocess,
``--workers`` at a time in this process and any number of processes sharing the study through its storage;
trials.json and the leaderboard list the whole study (see :mod:`manipred.training.sweep`)."""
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
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import write_json, write_text
from manipred.training.sweep.check import check_trials
from manipred.training.sweep.leaderboard import metric_text, write_leaderboard
from manipred.training.sweep.overlay import check_overrides, load_config, write_params
from manipred.training.sweep.pruning import PRUNED_FILE
from manipred.training.sweep.spec import default_goal, load_spec
from manipred.training.sweep.study import default_storage, open_study, suggest
from manipred.training.sweep.trial import Trial, now, read_metrics, short_names, trial_command, trial_id


def _error_line(log: Path, start: int) -> str:
    try:
        with open(log, "rb") as f:
            f.seek(start)
            text = f.read().decode(errors="replace")
    except OSError:
        return "no log"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln for ln in lines if ln.startswith("manipred: error:")]
    if errs:
        return errs[-1][len("manipred: error:"):].strip()
    return lines[-1] if lines else "exited without output"


class TrialRunner:
    """Runs trial subprocesses; remembers them so an interrupt can stop them all."""

    def __init__(self) -> None:
        self.procs: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = False

    def run(self, trial: Trial, env: dict, metric: str) -> Trial:
        trial.dir.mkdir(parents=True, exist_ok=True)
        log = trial.dir / "log.txt"
        trial.started, t0 = now(), time.monotonic()
        with open(log, "ab") as f:
            start = f.tell()
            f.write(f"=== {trial.started} {shlex.join(trial.command)}\n".encode())
            f.flush()
            with self.lock:
                if self.stopping:
                    trial.status = "interrupted"
                    return trial
                p = subprocess.Popen(trial.command, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env)
                self.procs.add(p)
            try:
                rc = p.wait()
            finally:
                with self.lock:
                    self.procs.discard(p)
        trial.finished, trial.seconds, trial.returncode = now(), round(time.monotonic() - t0, 1), rc
        if rc == 0 and read_metrics(trial, metric):
            trial.status, trial.error = "done", None
        elif self.stopping:
            trial.status, trial.error = "interrupted", "interrupted"
        else:
            trial.status = "failed"
            trial.error = _error_line(log, start) if rc != 0 else "finished without metrics.json"
        return trial

    def stop(self) -> None:
        with self.lock:
            self.stopping = True
            procs = list(self.procs)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _trial_env(sweep_name: str, trial: Trial, workers: int, storage: str) -> dict:
    env = dict(os.environ)
    env.setdefault("WANDB_MODE", "offline")
    env.setdefault("WANDB_RUN_GROUP", sweep_name)
    env.setdefault("WANDB_NAME", trial.id)
    env["MANIPRED_SWEEP"] = sweep_name
    env["MANIPRED_TRIAL_ID"] = trial.id
    env["MANIPRED_TRIAL_DIR"] = str(trial.dir)
    # the trial's pruning callback reports to this study (manipred.training.sweep.pruning)
    env["MANIPRED_OPTUNA_STORAGE"], env["MANIPRED_OPTUNA_STUDY"] = storage, sweep_name
    env["MANIPRED_OPTUNA_TRIAL"] = str(trial.number)
    if workers > 1 and "OMP_NUM_THREADS" not in env:
        env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


FINISHED = ("done", "pruned")


def study_trials(study) -> list[Trial]:
    """Every trial of the study that counts (not a retried failure, not a draw past ``n_trials``), by number."""
    frozen = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of") for t in frozen}
    out = []
    for ft in frozen:
        rec = ft.user_attrs.get("record")
        if ft.user_attrs.get("status") == "surplus" or ft.number in retried or not isinstance(rec, dict):
            continue
        t = Trial.from_record(rec)
        if ft.state.name == "RUNNING":
            t.status = "running"
        elif ft.state.name == "FAIL" and t.status in ("pending", "running"):
            t.status = "failed"  # its worker died before recording why
        out.append(t)
    return out


class Sweep:
    """One process's share of a study: asks for trials, runs them, tells their outcome, keeps DIR current."""

    def __init__(self, study, spec, name: str, storage: str, out: Path, base: Path, base_cfg: dict,
                 crossval: bool, overrides: list[str], metric: str, goal: str, workers: int, keys: list[str]) -> None:
        self.study, self.spec, self.name, self.storage, self.out = study, spec, name, storage, out
        self.base, self.base_cfg, self.crossval, self.overrides = base, base_cfg, crossval, overrides
        self.metric, self.goal, self.workers, self.keys = metric, goal, workers, keys
        self.shown = short_names(keys)
        self.lock = threading.Lock()
        self.runner = TrialRunner()
        self.state = {"name": name, "method": spec.method, "n_trials": spec.n_trials, "metric": metric,
                      "goal": goal, "storage": storage, "base": str(base), "crossval": crossval,
                      "overrides": overrides}

    def retry_failed(self) -> int:
        """Enqueue the values of each failed or interrupted trial again (once per run); they take the place
        of the failed ones in the ``n_trials`` count."""
        host = socket.gethostname()
        for ft in self.study.get_trials(deepcopy=False):
            worker = ft.user_attrs.get("worker")
            if ft.state.name == "RUNNING" and worker and worker[0] == host and not _alive(worker[1]):
                self.study.tell(ft.number, state=optuna_state("FAIL"))  # its worker on this machine was killed
        frozen = self.study.get_trials(deepcopy=False)
        retried = {t.user_attrs.get("retry_of") for t in frozen}
        n = 0
        for ft in frozen:
            if ft.state.name == "FAIL" and ft.user_attrs.get("status") != "surplus" and ft.number not in retried:
                self.study.enqueue_trial(ft.params, user_attrs={"retry_of": ft.number})
                n += 1
        return n

    def _counted(self, number: float, waiting: bool = True) -> int:
        frozen = self.study.get_trials(deepcopy=False)
        retried = {t.user_attrs.get("retry_of") for t in frozen}
        return sum(1 for t in frozen if t.number <= number and t.number not in retried
                   and t.user_attrs.get("status") != "surplus" and (waiting or t.state.name != "WAITING"))

    def next_trial(self):
        """The next optuna trial of this study, or None once ``n_trials`` trials are taken (by all workers)."""
        with self.lock:
            if self.runner.stopping or self._counted(float("inf"), waiting=False) >= self.spec.n_trials:
                return None  # all taken (an enqueued retry is still asked for: it takes a failed trial's place)
            trial = self.study.ask()
            # trial numbers are unique across workers: the first n_trials that count run, a later draw does not
            if self._counted(trial.number) > self.spec.n_trials:
                trial.set_user_attr("status", "surplus")
                self.study.tell(trial, state=optuna_state("FAIL"))
                return None
            trial.set_user_attr("worker", [socket.gethostname(), os.getpid()])
            params = suggest(trial, self.spec)
        tid = trial_id(params, self.shown, trial.number)
        tdir = self.out / "trials" / tid
        t = Trial(tid, params, tdir, number=trial.number)
        t.command = trial_command(self.base, tdir / "sweep_params.yaml", tdir, self.crossval, self.overrides)
        trial.set_user_attr("record", t.record())
        return trial, t

    def run_one(self, trial, t: Trial) -> Trial:
        write_params(t.dir / "sweep_params.yaml", self.base_cfg, t.params,
                     pruning=pruning_callback(self.spec, self.goal, t.dir))
        self.runner.run(t, _trial_env(self.name, t, self.workers, self.storage), self.metric)
        if t.status == "done" and (t.dir / PRUNED_FILE).is_file():
            t.status = "pruned"
        trial.set_user_attr("record", t.record())
        if t.status == "done" and t.metric is not None:
            self.study.tell(trial, t.metric)
        elif t.status == "pruned":
            self.study.tell(trial, state=optuna_state("PRUNED"))
        else:
            if t.status == "done":  # finished but its metrics.json lacks the metric: nothing to rank it by
                t.status, t.error = "failed", f"{self.metric} not in metrics.json"
                trial.set_user_attr("record", t.record())
            self.study.tell(trial, state=optuna_state("FAIL"))
        return t

    def work(self, report) -> None:
        while True:
            nxt = self.next_trial()
            if nxt is None:
                return
            report(self.run_one(*nxt))

    def save(self) -> list[Trial]:
        trials = study_trials(self.study)
        with self.lock:
            write_json(self.out / "trials.json", {"sweep": self.state, "trials": [t.record() for t in trials]})
            self.table = write_leaderboard(self.out, trials, self.keys, self.metric, self.goal)
        return trials


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError, TypeError):
        return True
    return True


def optuna_state(name: str):
    import optuna

    return getattr(optuna.trial.TrialState, name)


def pruning_callback(spec, goal: str, trial_dir: Path) -> dict | None:
    if spec.pruner is None:
        return None
    pr = spec.pruner
    # the pruner compares intermediate values the study's way: a value that goes the other way is negated
    negate = default_goal(pr["monitor"]) != goal
    return {"class_path": "manipred.training.sweep.pruning.OptunaPruning",
            "init_args": {"monitor": pr["monitor"], "negate": negate, "n_startup_trials": pr["n_startup_trials"],
                          "n_warmup_steps": pr["n_warmup_steps"], "trial_dir": str(trial_dir)}}


def run_sweep(base: str | Path, sweep: str | Path, out: str | Path | None = None, workers: int = 1,
              metric: str | None = None, mode: str | None = None, crossval: bool = False,
              dry_run: bool = False, top: int = 5, prepare: bool | None = None,
              overrides: list[str] | None = None, storage: str | None = None) -> list[Trial]:
    """Run this process's share of the study of ``sweep`` over ``base`` (with ``dry_run``: check every
    parameter's values with fit's parser and print the plan); ``overrides`` are fit's ``--key=value`` options,
    passed to every trial; ``storage`` an Optuna storage URL shared by every worker (see :mod:`manipred.training.sweep`)."""
    base, sweep = Path(base), Path(sweep)
    spec = load_spec(sweep)
    overrides = list(overrides or [])
    check_overrides(overrides, [p.key for p in spec.params])
    base_cfg = load_config(base)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    metric = metric or spec.metric
    goal = {"max": "maximize", "min": "minimize", None: None}[mode] or (
        spec.goal if metric == spec.metric else default_goal(metric))
    spec.goal = goal
    out = Path(out) if out else Path("runs") / "sweeps" / sweep.stem
    name = spec.name or out.resolve().name
    url = storage or default_storage(out)
    keys = [p.key for p in spec.params if p.varies]
    pruner = "none" if spec.pruner is None else f"median on {spec.pruner['monitor']}"
    checked = check_trials(base, base_cfg, spec, overrides)  # before any trial: one line naming the parameter
    head = (f"sweep {name}: {spec.method}, {spec.n_trials} trial(s), metric {metric} ({goal}), pruner {pruner}, "
            f"storage {url} -> {out}")
    if dry_run:
        print(head)
        print(f"checked {checked} trial config(s) (every value of every parameter) with fit's parser: OK")
        print("each trial runs: " + shlex.join(trial_command(base, out / "trials" / "<trial>" / "sweep_params.yaml",
                                                           out / "trials" / "<trial>", crossval, overrides)))
        return []

    _claim_dir(out, base, base_cfg, sweep, overrides)
    study = open_study(spec, name, url)
    sw = Sweep(study, spec, name, url, out, base, base_cfg, crossval, overrides, metric, goal, workers, keys)
    retried = sw.retry_failed()
    before = sum(t.status in FINISHED for t in study_trials(study))
    print(head + f"; {before} finished before" + (f", {retried} failed trial(s) to retry" if retried else ""),
          flush=True)
    old_term = _on_sigterm()

    def report(t: Trial) -> None:
        n = sum(x.status in FINISHED for x in sw.save())
        if t.status in FINISHED:
            print(f"[{n}/{spec.n_trials}] {t.id}: {t.status} in {t.seconds:.0f}s{metric_text(t, metric)}", flush=True)
        else:
            print(f"[{n}/{spec.n_trials}] {t.id}: {t.status}: {t.error} (log: {t.dir / 'log.txt'})", flush=True)

    try:
        if prepare if prepare is not None else workers > 1:
            _prepare(base, out, crossval)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(sw.work, report) for _ in range(workers)]
            try:
                for fut in as_completed(futures):
                    fut.result()
            except BaseException:
                sw.runner.stop()
                raise
    finally:
        _restore_sigterm(old_term)
        trials = sw.save()
    failed = [t for t in trials if t.status not in (*FINISHED, "running")]
    print(f"leaderboard ({metric}, {goal}, {len(trials)} trial(s) of study {name}): {out / 'leaderboard.md'}")
    print("\n".join(sw.table[:2 + max(0, top)]))
    if failed:
        print(f"{len(failed)} of {len(trials)} trial(s) failed: see {out / 'trials.json'}; "
              f"the same command retries them")
    return trials


def _claim_dir(out: Path, base: Path, base_cfg: dict, sweep: Path, overrides: list[str]) -> None:
    saved = out / "base.yaml"
    try:  # trials run with other fit options must not be reused as if they were these
        before_opts = json.loads((out / "trials.json").read_text())["sweep"].get("overrides", [])
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
        before_opts = None
    if before_opts is not None and before_opts != overrides:
        raise ConfigError(f"{out}: swept before with other fit options ({' '.join(before_opts) or 'none'}; now "
                          f"{' '.join(overrides) or 'none'}); use another --out or the same options")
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


def _prepare(base: Path, out: Path, crossval: bool) -> None:
    """Generate/track/cache the base config's data once, so parallel trials do not all do it at the same time."""
    log = out / "prepare.log"
    with open(log, "ab") as f:
        f.write(f"=== {now()} extract --config {base}\n".encode())
        f.flush()
        rc = subprocess.call([sys.executable, "-m", "manipred.apps.cli", "extract", "--config", str(base)],
                             stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    if rc != 0:
        print(f"note: preparing the data once failed (see {log}); each trial prepares its own")


def _on_sigterm():
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return None


def _restore_sigterm(old) -> None:
    if old is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, old)
