"""Running a sweep: this process's share of an Optuna study, ``--workers`` trials at a time, each one a fit
subprocess. Any number of processes share the study through its storage; trials.json and the leaderboard list
the whole study."""
from __future__ import annotations

import csv
import io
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
from manipred.training.sweep.pruning import ENV, PRUNED_FILE
from manipred.training.sweep.spec import MAIN_METRICS, default_goal, load_spec
from manipred.training.sweep.study import open_study, suggest
from manipred.training.sweep.trial import (Trial, check_overrides, check_trials, fmt_value, load_config, now,
                                           short_names, trial_command, trial_id, write_params)

FINISHED = ("done", "pruned")
State = optuna.trial.TrialState


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError, TypeError):  # someone else's process, or not a pid: not known to be gone
        pass
    return True


class Sweep:
    """One process's share of a study: asks for trials, runs them, tells their outcome, keeps DIR current."""

    def __init__(self, study, spec, out: Path, base: Path, base_cfg: dict, state: dict, workers: int) -> None:
        self.study, self.spec, self.out, self.base, self.base_cfg = study, spec, out, base, base_cfg
        self.state, self.metric, self.workers = state, state["metric"], workers  # state: trials.json's "sweep"
        self.keys = [p.key for p in spec.params if p.varies]
        self.lock, self.procs, self.stopping = threading.RLock(), set(), False  # re-entered by stop() on a signal

    def counting(self) -> list:
        """The study's trials that count towards ``n_trials``: not a retried failure, not a draw past ``n_trials``."""
        trials = self.study.get_trials(deepcopy=False)
        retried = {t.user_attrs.get("retry_of") for t in trials}
        return [t for t in trials if t.user_attrs.get("status") != "surplus" and t.number not in retried]

    def trials(self) -> list[Trial]:
        """Every trial of the study that counts, by number, from the record it keeps in the study."""
        out = []
        for ft in self.counting():
            if isinstance(record := ft.user_attrs.get("record"), dict):
                t = Trial.from_record(record)
                if ft.state == State.RUNNING:
                    t.status = "running"
                elif ft.state == State.FAIL and t.status in ("pending", "running"):
                    t.status = "failed"  # its worker died before recording why
                out.append(t)
        return out

    def retry_failed(self) -> int:
        """Enqueue each failed or interrupted trial's values again, once; the retry takes its place in the
        ``n_trials`` count. A running trial whose worker on this machine is gone was killed: it failed."""
        for ft in self.study.get_trials(deepcopy=False, states=(State.RUNNING,)):
            if (w := ft.user_attrs.get("worker")) and w[0] == socket.gethostname() and not _alive(w[1]):
                self.study.tell(ft.number, state=State.FAIL)
        failed = [ft for ft in self.counting() if ft.state == State.FAIL]
        for ft in failed:
            self.study.enqueue_trial(ft.params, user_attrs={"retry_of": ft.number})
        return len(failed)

    def next_trial(self):
        """The next Optuna trial and its :class:`Trial`, or None once ``n_trials`` are taken by all workers."""
        n = self.spec.n_trials
        with self.lock:  # asks in turn: two threads must not pop the same enqueued retry
            if self.stopping or sum(t.state != State.WAITING for t in self.counting()) >= n:
                return None  # an enqueued retry is still asked for: it takes a failed trial's place
            trial = self.study.ask()
            if sum(t.number <= trial.number for t in self.counting()) > n:  # numbers are unique: the first n run
                trial.set_user_attr("status", "surplus")
                self.study.tell(trial, state=State.FAIL)
                return None
            trial.set_user_attr("worker", [socket.gethostname(), os.getpid()])
            params = suggest(trial, self.spec)
        tid = trial_id(params, short_names(self.keys), trial.number)
        t = Trial(tid, trial.number, params=params, dir=self.out / "trials" / tid)
        t.command = trial_command(self.base, t.dir / "sweep_params.yaml", t.dir, self.state["crossval"],
                                  self.state["overrides"])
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
                self.study.tell(trial, state=State.PRUNED if t.status == "pruned" else State.FAIL)
            self.report(t)

    def pruning(self, trial_dir: Path) -> dict | None:
        if (pr := self.spec.pruner) is None:
            return None
        # the pruner compares intermediate values the study's way: a value that goes the other way is negated
        return {"class_path": "manipred.training.sweep.pruning.OptunaPruning",
                "init_args": {"monitor": pr["monitor"], "negate": default_goal(pr["monitor"]) != self.spec.goal,
                              "n_startup_trials": pr["n_startup_trials"], "n_warmup_steps": pr["n_warmup_steps"],
                              "trial_dir": str(trial_dir)}}

    def env(self, t: Trial) -> dict:
        name, env = self.state["name"], dict(os.environ)
        for k, v in (("WANDB_MODE", "offline"), ("WANDB_RUN_GROUP", name), ("WANDB_NAME", t.id),
                     ("PYTHONUNBUFFERED", "1")):
            env.setdefault(k, v)
        if self.workers > 1:
            env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // self.workers)))
        env.update(zip(ENV, (self.state["storage"], name, str(t.number))))  # for the pruning callback
        env.update(MANIPRED_SWEEP=name, MANIPRED_TRIAL_ID=t.id, MANIPRED_TRIAL_DIR=str(t.dir))
        return env

    def run(self, t: Trial) -> None:
        t.started, t0 = now(), time.monotonic()
        with open(t.dir / "log.txt", "ab+") as f:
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
            f.seek(start)
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
        t.finished, t.seconds = now(), round(time.monotonic() - t0, 1)
        if t.returncode == 0 and t.read_metrics(self.metric):
            t.status, t.error = ("pruned" if (t.dir / PRUNED_FILE).is_file() else "done"), None
            if t.metric is None:  # nothing to rank it by
                t.status, t.error = "failed", f"{self.metric} not in metrics.json"
        elif self.stopping:
            t.status, t.error = "interrupted", "interrupted"
        elif t.returncode != 0:
            errors = [ln[len("manipred: error:"):].strip() for ln in lines if ln.startswith("manipred: error:")]
            t.status, t.error = "failed", (errors or lines)[-1]  # lines: at least the command's header
        else:
            t.status, t.error = "failed", "finished without metrics.json"

    def stop(self, *signal_args) -> None:
        """Stop every trial this process runs (they are recorded as interrupted); as the SIGINT/SIGTERM handler,
        then interrupt the sweep."""
        with self.lock:
            self.stopping, procs = True, list(self.procs)
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        if signal_args:
            raise KeyboardInterrupt

    def save(self) -> list[Trial]:
        trials = self.trials()
        with self.lock:
            write_json(self.out / "trials.json", {"sweep": self.state, "trials": [t.record() for t in trials]})
            self.table = write_leaderboard(self.out, trials, self.keys, self.metric, self.spec.goal)
        return trials

    def report(self, t: Trial) -> None:
        head = f"[{sum(x.status in FINISHED for x in self.save())}/{self.spec.n_trials}] {t.id}: {t.status}"
        if t.status not in FINISHED:
            print(f"{head}: {t.error} (log: {t.dir / 'log.txt'})", flush=True)
            return
        shown = [f"{k}={t.metrics[k]:.3f}" for k in dict.fromkeys([self.metric, *MAIN_METRICS]) if k in t.metrics]
        print(f"{head} in {t.seconds:.0f}s " + (" ".join(shown) or f"({self.metric} not in metrics.json)"), flush=True)


def write_leaderboard(out: Path, trials: list[Trial], keys: list[str], metric: str, goal: str) -> list[str]:
    """leaderboard.csv (full dotted names) and leaderboard.md (short names): sorted by the metric, pruned trials
    next, failed ones last; returns the markdown table's lines."""
    sign = -1.0 if goal == "maximize" else 1.0
    rows = sorted(trials, key=lambda t: ({"done": 0, "pruned": 1}.get(t.status, 2), t.metric is None,
                                         sign * (t.metric or 0.0), t.number or 0))
    cols = [k for k in MAIN_METRICS if k != "force_mae" or any("force_mae" in t.metrics for t in trials)]
    cols = cols if metric in cols else [metric, *cols]
    if any(f"{metric}_std" in t.metrics for t in trials):
        cols.insert(cols.index(metric) + 1, f"{metric}_std")
    names, buf = short_names(keys), io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "trial", *keys, *cols, "status", "error"])
    head = ["rank", "trial", *[names[k] for k in keys], *[f"**{c}**" if c == metric else c for c in cols], "status"]
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, t in enumerate(rows, 1):
        values, scores = [t.params.get(k) for k in keys], [t.metrics.get(c) for c in cols]
        w.writerow([i, t.id, *[json.dumps(v) if isinstance(v, (list, dict)) else v for v in values],
                    *["" if s is None else s for s in scores], t.status, t.error or ""])
        cells = [str(i), f"`{t.id}`", *[fmt_value(v).replace("|", "\\|") for v in values],
                 *["" if s is None else f"{s:.3f}" for s in scores],
                 t.status if not t.error else f"{t.status}: {t.error}".replace("|", "\\|")]
        table.append("| " + " | ".join(cells) + " |")
    write_text(out / "leaderboard.csv", buf.getvalue())
    write_text(out / "leaderboard.md", f"# Sweep {out.name}: {metric} ({goal})\n\n" + "\n".join(table) + "\n")
    return table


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
    state = {"name": name, "method": spec.method, "n_trials": spec.n_trials, "metric": metric, "goal": spec.goal,
             "storage": url, "base": str(base), "crossval": crossval, "overrides": overrides}
    sw = Sweep(open_study(spec, name, url), spec, out, base, base_cfg, state, workers)
    retried = sw.retry_failed()
    before = sum(t.status in FINISHED for t in sw.trials())
    print(head + f"; {before} finished before" + (f", {retried} failed trial(s) to retry" if retried else ""),
          flush=True)
    main_thread = threading.current_thread() is threading.main_thread()
    old = [(s, signal.signal(s, sw.stop)) for s in (signal.SIGINT, signal.SIGTERM)] if main_thread else []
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
    except (OSError, ValueError, LookupError, TypeError, AttributeError):
        before_opts = overrides
    if before_opts != overrides:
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
