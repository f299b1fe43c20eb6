"""The Optuna study under a sweep: its storage, sampler and pruner, and a trial's values drawn from the spec."""
from __future__ import annotations

import json
import logging
import time
from typing import Any

import optuna

from manipred.core.errors import ConfigError
from manipred.training.sweep.spec import Param, SweepSpec

optuna.logging.set_verbosity(logging.ERROR)  # the sweep prints each trial's fate itself


def _storage_error(url: str, e: Exception) -> ConfigError:
    return ConfigError(f"--storage {url}: {str(e).splitlines()[0] if str(e) else type(e).__name__}")


def open_storage(url: str):
    """Any Optuna storage URL, or ``journal:F`` for a journal file on a shared file system (no database)."""
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            return optuna.storages.JournalStorage(JournalFileBackend(url[len("journal:"):]))
        # SQLite: concurrent workers wait for the file's lock rather than fail at once
        return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}}
                                          if url.startswith("sqlite") else {})
    except Exception as e:  # noqa: BLE001 - sqlalchemy/optuna raise many kinds; the user needs the URL and why
        raise _storage_error(url, e) from None


class PerTrialSeed(optuna.samplers.BaseSampler):
    """Trial ``n`` draws from a sampler seeded by (seed, n): a study's trials are reproducible whatever the
    number of workers, and workers sharing a study never replay each other's draws."""

    def __init__(self, factory, seed: int) -> None:
        self.factory, self.seed, self.by_number = factory, seed, {}

    def _of(self, trial):
        if trial.number not in self.by_number:
            self.by_number[trial.number] = self.factory(seed=(self.seed * 1_000_003 + trial.number) % (1 << 31))
        return self.by_number[trial.number]

    def before_trial(self, study, trial) -> None:
        self._of(trial).before_trial(study, trial)

    def infer_relative_search_space(self, study, trial):
        return self._of(trial).infer_relative_search_space(study, trial)

    def sample_relative(self, study, trial, search_space):
        return self._of(trial).sample_relative(study, trial, search_space)

    def sample_independent(self, study, trial, name, distribution):
        return self._of(trial).sample_independent(study, trial, name, distribution)

    def after_trial(self, study, trial, state, values) -> None:
        self.by_number.pop(trial.number, self._of(trial)).after_trial(study, trial, state, values)


class _Grid(optuna.samplers.GridSampler):
    def after_trial(self, study, trial, state, values) -> None:
        pass  # the sweep counts its trials (n_trials) and retries failed ones itself


def _choices(p: Param) -> list:
    """Optuna's categorical choices must be None/bool/int/float/str; a list or mapping value is its index."""
    if all(v is None or isinstance(v, (bool, int, float, str)) for v in p.values):
        return list(p.values)
    return list(range(len(p.values)))


def make_sampler(spec: SweepSpec):
    if spec.method == "grid":  # trial n < grid size takes grid point n, so concurrent workers never collide
        return _Grid({p.key: _choices(p) for p in spec.params if p.kind == "values"}, seed=spec.seed)
    return PerTrialSeed(optuna.samplers.TPESampler if spec.method == "tpe" else optuna.samplers.RandomSampler,
                        spec.seed)


def open_study(spec: SweepSpec, name: str, url: str):
    pruner = optuna.pruners.NopPruner() if spec.pruner is None else optuna.pruners.MedianPruner(
        n_startup_trials=spec.pruner["n_startup_trials"], n_warmup_steps=spec.pruner["n_warmup_steps"])
    if "://" not in url and not url.startswith("journal:"):  # not worth the retries below
        raise ConfigError(f"--storage {url}: expected an Optuna storage URL such as sqlite:///study.db, "
                          f"postgresql://... or journal:FILE")
    for attempt in range(5):
        try:
            study = optuna.create_study(study_name=name, storage=open_storage(url), sampler=make_sampler(spec),
                                        pruner=pruner, direction=spec.goal, load_if_exists=True)
            break
        except ValueError as e:
            raise ConfigError(f"--storage {url}: study {name!r}: {e}") from None
        except Exception as e:  # noqa: BLE001 - workers started together race to create the tables and the study
            if attempt == 4:
                raise e if isinstance(e, ConfigError) else _storage_error(url, e) from None
            time.sleep(0.5 + attempt)
    if study.direction.name.lower() != spec.goal:
        raise ConfigError(f"--storage {url}: study {name!r} exists and goes the other way "
                          f"({study.direction.name.lower()}); use another sweep name")
    saved, mine = study.user_attrs.get("spec"), json.dumps(spec.raw, sort_keys=True, default=str)
    if saved is None:
        study.set_user_attr("spec", mine)
    elif saved != mine:
        raise ConfigError(f"--storage {url}: study {name!r} was started with another sweep spec; "
                          f"give this one another name (SWEEP.yaml name:) or use another storage")
    return study


def suggest(trial, spec: SweepSpec) -> dict[str, Any]:
    """The trial's values (dotted key -> value), drawn through Optuna so the sampler sees every choice."""
    out = {}
    for p in spec.params:
        if p.kind == "constant":
            out[p.key] = p.values[0]
        elif p.kind == "values":
            choices = _choices(p)
            out[p.key] = p.values[choices.index(trial.suggest_categorical(p.key, choices))]
        elif p.kind == "int_uniform":
            out[p.key] = trial.suggest_int(p.key, int(p.low), int(p.high))
        else:
            out[p.key] = trial.suggest_float(p.key, float(p.low), float(p.high), log=p.kind == "log_uniform")
    return out
