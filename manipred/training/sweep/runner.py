"""Running a sweep: trial subprocesses ``--workers`` at a time, resumable, interruptible, with the sweep folder's
trials.json and leaderboard kept current (see :mod:`manipred.training.sweep`)."""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import yaml

from manipred.core.errors import ConfigError
from manipred.core.io import write_json, write_text
from manipred.training.sweep.expand import expand, short_names, trial_id
from manipred.training.sweep.leaderboard import metric_text, write_leaderboard
from manipred.training.sweep.overlay import check_overrides, load_config, overlay, write_params
from manipred.training.sweep.spec import default_goal, load_spec
from manipred.training.sweep.trial import Trial, now, read_metrics, trial_command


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


def _trial_env(sweep_name: str, trial: Trial, workers: int) -> dict:
    env = dict(os.environ)
    env.setdefault("WANDB_MODE", "offline")
    env.setdefault("WANDB_RUN_GROUP", sweep_name)
    env.setdefault("WANDB_NAME", trial.id)
    env["MANIPRED_SWEEP"] = sweep_name
    env["MANIPRED_TRIAL_ID"] = trial.id
    env["MANIPRED_TRIAL_DIR"] = str(trial.dir)
    if workers > 1 and "OMP_NUM_THREADS" not in env:
        env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def run_sweep(base: str | Path, sweep: str | Path, out: str | Path | None = None, workers: int = 1,
              metric: str | None = None, mode: str | None = None, crossval: bool = False,
              dry_run: bool = False, top: int = 5, prepare: bool | None = None,
              overrides: list[str] | None = None) -> list[Trial]:
    """Run (or, with ``dry_run``, list) every trial of ``sweep`` over ``base``; ``overrides`` are fit's
    ``--key=value`` options, passed to every trial (see :mod:`manipred.training.sweep`)."""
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
    out = Path(out) if out else Path("runs") / "sweeps" / sweep.stem
    name = spec.name or out.resolve().name
    combos = expand(spec)
    keys = [p.key for p in spec.params if p.varies]
    shown = short_names(keys)
    trials = []
    for params in combos:
        overlay(base_cfg, params)  # a key that cannot be set is a spec error: report it before running anything
        tid = trial_id(params, shown)
        tdir = out / "trials" / tid
        t = Trial(tid, params, tdir)
        t.command = trial_command(base, tdir / "sweep_params.yaml", tdir, crossval, overrides)
        trials.append(t)
    if len(combos) < (spec.n_trials or 0):
        print(f"note: {spec.n_trials - len(combos)} repeated draw(s) dropped: {len(combos)} distinct trials")

    if dry_run:
        print(f"sweep {name}: {spec.method}, {len(trials)} trial(s), metric {metric} ({goal}) -> {out}")
        for i, t in enumerate(trials, 1):
            state = "done before" if (t.dir / "metrics.json").is_file() else "to run"
            print(f"[{i}/{len(trials)}] {t.id} ({state}): {shlex.join(t.command)}")
            print(f"    sweep_params.yaml: {json.dumps(overlay(base_cfg, t.params), default=str)}")
        return trials

    _claim_dir(out, base, base_cfg, sweep, overrides)
    previous = _previous(out)
    todo = []
    for t in trials:
        if read_metrics(t, metric):
            t.status = "skipped"
            old = previous.get(t.id, {})
            t.started, t.finished, t.seconds = old.get("started"), old.get("finished"), old.get("seconds")
        else:
            todo.append(t)
    state = {"name": name, "method": spec.method, "metric": metric, "goal": goal, "base": str(base),
             "sweep": str(sweep), "crossval": crossval, "workers": workers, "overrides": overrides}

    def save() -> None:
        write_json(out / "trials.json", {"sweep": state, "trials": [t.record() for t in trials]})

    n, done = len(trials), 0
    print(f"sweep {name}: {spec.method}, {n} trial(s) ({n - len(todo)} done before), {workers} worker(s), "
          f"metric {metric} ({goal}) -> {out}")
    for t in trials:
        if t.status == "skipped":
            done += 1
            print(f"[{done}/{n}] {t.id}: done before, skipped{metric_text(t, metric)}")
    save()
    runner = TrialRunner()
    old_term = _on_sigterm()
    try:
        if todo and (prepare if prepare is not None else workers > 1 and len(todo) > 1):
            _prepare(base, out, crossval)
        for t in todo:
            write_params(t.dir / "sweep_params.yaml", base_cfg, t.params)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(runner.run, t, _trial_env(name, t, workers), metric) for t in todo]
            try:
                for fut in as_completed(futures):
                    t = fut.result()
                    done += 1
                    if t.status == "done":
                        print(f"[{done}/{n}] {t.id}: done in {t.seconds:.0f}s{metric_text(t, metric)}", flush=True)
                    else:
                        print(f"[{done}/{n}] {t.id}: {t.status}: {t.error} (log: {t.dir / 'log.txt'})", flush=True)
                    save()
            except BaseException:
                runner.stop()
                for f in futures:
                    f.cancel()
                raise
    except BaseException:
        for t in todo:
            if t.status == "pending":
                t.status = "interrupted"
        save()
        write_leaderboard(out, trials, keys, metric, goal)
        raise
    finally:
        _restore_sigterm(old_term)
    save()
    table = write_leaderboard(out, trials, keys, metric, goal)
    failed = [t for t in trials if t.status not in ("done", "skipped")]
    print(f"leaderboard ({metric}, {goal}): {out / 'leaderboard.md'}")
    print("\n".join(table[:2 + max(0, top)]))
    if failed:
        print(f"{len(failed)} of {n} trial(s) failed: see {out / 'trials.json'}")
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


def _previous(out: Path) -> dict:
    try:
        data = json.loads((out / "trials.json").read_text())
        return {t["id"]: t for t in data.get("trials", []) if isinstance(t, dict) and "id" in t}
    except (OSError, json.JSONDecodeError, AttributeError, TypeError):
        return {}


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
