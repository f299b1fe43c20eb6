"""LightningCLI: the parser every command shares (fit's options, resolved and checked) and the validate/test/
predict subcommands; ``fit`` and ``crossval`` build their folds through ``instantiate``."""
from __future__ import annotations

import copy
import functools
import logging
import sys
import warnings
from pathlib import Path
from typing import Optional, Union

from jsonargparse import ArgumentError, Namespace
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from manipred.core.contract import save_predictions
from manipred.core.errors import ConfigError
from manipred.core.io import read_checkpoint
from manipred.core.registry import DecisionSpec, plain as _plain
from manipred.core.typed_config import NamelessSpec, explain, lookup, resolve_specs, without_options
from manipred.decision import DEFAULT, UNTUNED_FALLBACK, build
from manipred.decision.tuning import TuningConfig
from manipred.evaluation.metrics import EvalConfig
from manipred.evaluation.results import write_results
from manipred.features.datamodule import SequenceDataModule
from manipred.training.checks import check_training, check_values, untrained
from manipred.training.loggers import default_logger_specs, log_final_metrics


class ConfigToLoggers(SaveConfigCallback):
    """Saves config.yaml (as Lightning does) and logs the resolved config once, as ``config``, to each logger."""

    def save_config(self, trainer, pl_module, stage: str) -> None:
        text = self.parser.dump(self.config, skip_none=False)
        for logger in trainer.loggers:
            logger.log_hyperparams({"config": text})


class ManipredCLI(LightningCLI):
    def add_arguments_to_parser(self, parser) -> None:
        parser.add_argument("--plugins", type=Union[str, list[str]], default=[],
                            help="plugin .py files or folders to load (also read before parsing)")
        parser.add_dataclass_arguments(EvalConfig, "eval", default=EvalConfig(),
                                       help="evaluator settings (manipred.evaluation.metrics.EvalConfig)")
        parser.add_argument("--decision", type=Optional[DecisionSpec], default=None,
                            help="decision rule (kind decision: stable, threshold, teaser), e.g. '{name: threshold, "
                                 "confidence: margin}'; parameters left out are tuned on the training fold by fit "
                                 "(default: threshold, tuned); test/predict use the checkpoint's unless given")
        parser.add_dataclass_arguments(TuningConfig, "tuning", default=TuningConfig(),
                                       help="how fit tunes the decision rule (inner folds, objective, calibration)")
        parser.add_argument("--lockstep", type=Optional[bool], default=None,
                            help="train the run's models (every fold's final and inner tuning models) in lockstep, "
                                 "in one process (manipred.training.lockstep), when all of them support it; by default "
                                 "on the CPU, where it is measured faster. false: one Lightning fit each")
        parser.add_argument("--seeds", type=int, default=1,
                            help="fit/crossval: train every fold with N seeds (seed_everything, +1, ...), in one plan; "
                                 "metrics.json gets n_seeds, per_seed and the mean over seeds, with ci95")
        parser.add_argument("--plots", type=bool, default=True,
                            help="write the figures (plots/) after testing; false: metrics.json, report.md and "
                                 "predictions.npz only, and no stale figure is left (quicker sweeps and checks)")
        parser.add_argument("--eval_untrained", type=bool, default=False,
                            help="fit with nothing to train (trainer.max_epochs 0): evaluate the initial weights "
                                 "instead of failing in one line; metrics.json and the report say so")
        parser.set_defaults({"model": {"class_path": "manipred.models.module.ManipulationModule"}})

    def before_instantiate_classes(self) -> None:
        cfg = self.config[self.subcommand] if self.subcommand else self.config
        check_training(cfg, self.subcommand)
        if cfg.trainer.get("logger") is None:  # not set by the user: CSV always + W&B offline
            cfg.trainer.logger = default_logger_specs(cfg.trainer.default_root_dir)
        callbacks = list(cfg.trainer.get("callbacks") or [])
        if self.subcommand in ("fit", None) and not any("ModelCheckpoint" in str(c.get("class_path", "")) for c in callbacks
                                                if isinstance(c, Namespace)):
            # RUN/checkpoints/last.ckpt after every epoch: an interrupted fit resumes from it (see before_fit)
            callbacks.append(Namespace(class_path="lightning.pytorch.callbacks.ModelCheckpoint", init_args=Namespace(
                dirpath=str(Path(cfg.trainer.default_root_dir) / "checkpoints"), save_last=True, save_top_k=1, every_n_epochs=1)))
            cfg.trainer.callbacks = callbacks
        if cfg.trainer.get("strategy") == "ddp":  # Lightning's ddp, minus the DDP wrapper for parameter-free baselines
            cfg.trainer.strategy = Namespace(class_path="manipred.training.strategies.ParameterFreeDDPStrategy",
                                             init_args=Namespace())

    def parse_arguments(self, parser, args) -> None:
        """Parse, then resolve every component spec through the registry (a misspelled name, argument or choice
        fails here in one line, before anything is built or read); ``--print_config`` prints the resolved config."""
        args = [str(a) for a in args]
        printing = [a for a in args if a == "--print_config" or a.startswith("--print_config=")]
        args = [a for a in args if a not in printing]
        subs = parser._subcommands_action._name_parser_map if parser._subcommands_action else {}  # none: instantiate()
        sub = args[0] if args and args[0] in subs else None
        subparser = subs[sub] if sub else parser
        try:
            self.config = parser.parse_args(args)
        except ArgumentError as e:
            try:
                defaults = subparser.get_defaults()
            except Exception:  # noqa: BLE001 - the suggestions are a help, never a second failure
                defaults = None
            msg = explain(subparser, e, defaults, prog=f"manipred {sub}" if sub else "manipred")
            if msg is None:
                raise
            raise ConfigError(msg) from None
        self._resolve(parser, subparser, sub, args)
        if printing:
            flags = set(printing[-1].partition("=")[2].split(",")) - {""}
            sys.stdout.write(subparser.dump(_cfg_of(self.config, sub), skip_none="skip_null" in flags,
                                            skip_default="skip_default" in flags))
            raise SystemExit(0)
        check_values(_cfg_of(self.config, sub))

    def _resolve(self, parser, subparser, sub, args: list[str]) -> None:
        """Resolve the specs; a dotted override of a spec written by name alone (``tracker: camshift`` and
        ``--data.tracker.h_bins 8``) keeps that name: it is read from the config parsed without the override."""
        stripped: dict[str, list[str]] = {}
        for _ in range(16):
            try:
                return resolve_specs(subparser, _cfg_of(self.config, sub), prior=lambda w: lookup(
                    _cfg_of(parser.parse_args(stripped[w]), sub), w) if w in stripped else None)
            except NamelessSpec as e:
                if e.where in stripped:
                    raise
                stripped[e.where] = without_options(args, f"--{e.where}.")

    def _parse_ckpt_path(self) -> None:
        """A ``--ckpt_path`` that is missing, corrupt or not from manipred fails in one line; LightningCLI reads
        the checkpoint's hyperparameters here, while parsing, and would end in a traceback."""
        sub = self.config.get("subcommand")
        ckpt = self.config[sub].get("ckpt_path") if sub else None
        if ckpt is not None and str(ckpt) not in ("last", "best", "hpc", "registry"):
            read_checkpoint(ckpt)
        super()._parse_ckpt_path()
        if sub:  # the checkpoint's hyperparameters are specs too (older checkpoints: short forms)
            resolve_specs(self.parser._subcommands_action._name_parser_map[sub], self.config[sub])

    def _run_dir(self) -> Path:
        return Path(self.trainer.default_root_dir)

    def _config_text(self) -> str | None:
        try:
            return self.parser.dump(self.config, skip_none=False)
        except Exception:  # the config dump is a convenience for the report, never a reason to fail
            return None

    def _cfg(self):
        return self.config.get(self.subcommand, self.config) if self.subcommand else self.config

    def _decision_record(self) -> dict:
        """The rule this run evaluates with: one given in full on the command line/config, else the
        checkpoint's (tuned by fit), else (checkpoints from before decision rules) the stable k=5/τ=0.5 rule."""
        spec = self._cfg().get("decision")
        if spec is not None and self.subcommand != "fit":
            rule = build(_plain(spec))
            if rule.needs_tuning:
                raise ConfigError(f"decision {_plain(spec)!r}: parameters to tune are only tuned by fit; give them "
                                  f"all, or leave decision out to use the checkpoint's tuned rule")
            return {"rule": rule.spec(), "tuning": None}
        return getattr(self.model, "manipred_decision", None) or {"rule": dict(UNTUNED_FALLBACK), "tuning": None}

    def after_test(self) -> None:
        metrics = write_run(self, self.model, "test")
        if metrics is not None:
            print(summary_line(metrics, self._run_dir()))

    def after_predict(self) -> None:
        path = self._run_dir() / "predictions.npz"
        save_predictions(self.model.test_predictions, path)
        print(f"wrote {len(self.model.test_predictions)} sequence predictions to {path}")


def write_run(cli: "ManipredCLI", model, stage: str, step: int | None = None) -> dict | None:
    """The results of ``model``'s test predictions in the run directory (rank 0; None elsewhere), logged."""
    if not cli.trainer.is_global_zero:
        return None
    run, cfg = cli._run_dir(), cli._cfg()
    metrics = write_results(model.test_predictions, run, _plain(cfg.get("eval") or {}),
                            title=f"manipred {stage}: {run.name}", config_text=cli._config_text(),
                            decision=cli._decision_record(), plots=cfg.get("plots", True),
                            untrained=untrained(cfg, stage))
    log_final_metrics(cli.trainer, metrics, step)
    return metrics


def _cfg_of(config, sub):
    return config[sub] if sub else config


def detached_copy(model, trainer, datamodule=None):
    """A deep copy of ``model`` in which every reference to ``trainer``, its loggers and the data module is None:
    copying those would copy the loggers (each W&B logger copy re-attaches to the run and warns) and the data.
    The CLI's callables (the optimizer factory) are shared, not copied: jsonargparse's hold the whole parsed
    config, data module and its memory-mapped features included, which a copy would read into memory."""
    shared = [trainer, *trainer.loggers, getattr(trainer, "datamodule", None), datamodule]
    memo = {id(x): None for x in shared if x is not None}
    memo.update({id(v): v for v in vars(model).values() if isinstance(v, functools.partial)})
    return copy.deepcopy(model, memo)


def summary_line(metrics: dict, run_dir: Path) -> str:
    parts = [f"{k}={metrics[k]:.3f}" for k in ("acc_frame", "acc_video", "hm", "force_mae")
             if isinstance(metrics.get(k), float)]
    chance = metrics.get("chance")
    if isinstance(chance, float):
        parts.append(f"(chance {chance:.3f})")
    mark = "UNTRAINED weights (fit --eval_untrained): " if metrics.get("untrained") else ""
    return f"{mark}{' '.join(parts)} -> {run_dir / 'metrics.json'}"


def _quiet_lightning() -> None:
    """Keep the console to what a user acts on: no tips, no upstream deprecation chatter."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
                 "lightning.pytorch.accelerators.cuda", "lightning.pytorch.trainer.connectors.logger_connector"):
        logging.getLogger(name).setLevel(logging.WARNING)
    for pattern in (".*tensorboardX.*", ".*LeafSpec.*", ".*weights_only.*", ".*litlogger.*", ".*litmodels.*",
                    ".*does not have many workers.*", ".*Total length of .* across ranks is zero.*",
                    ".*returned `None`, this fit will run with no optimizer.*", ".*GPU available.*", ".*TPU available.*",
                    ".*but have no `val_dataloader`.*", ".*args parameter is intended to run from within Python.*",
                    # V+F: the frozen force stage stays in eval mode while the action model trains, by design
                    r".*module\(s\) in eval mode at the start of training.*",
                    # baselines: no validation step by design; under DDP the test sampler's repeats are removed
                    ".*have no `validation_step`.*", ".*Using `DistributedSampler` with the dataloaders.*"):
        warnings.filterwarnings("ignore", message=pattern)


def run_lightning(args: list[str]) -> int:
    """``fit|validate|test|predict`` with ``args`` (the command line after ``manipred``; sys.argv is not read)."""
    _cli(list(args))
    return 0


class _Parsed(Exception):
    def __init__(self, config) -> None:
        super().__init__("parsed")
        self.config = config


class _ParseOnly(ManipredCLI):
    """Parses and resolves like ``ManipredCLI`` (same options, same checks), then stops: nothing is built."""

    def _parse_ckpt_path(self) -> None:
        super()._parse_ckpt_path()
        raise _Parsed(self.config)


def parse_config(args: list[str]):
    """The resolved config (a jsonargparse Namespace) of ``args`` = ``[subcommand, options...]``, exactly as that
    subcommand parses it (every dotted override, every check); nothing is instantiated and no data is read."""
    try:
        _cli(list(args), _ParseOnly)
    except _Parsed as p:
        return p.config[args[0]]
    raise AssertionError("_ParseOnly always stops after parsing")


def instantiate(args: list[str]) -> "ManipredCLI":
    """The model, data module and trainer a ``fit`` with ``args`` would use, built but not run (no subcommand)."""
    return _cli(list(args), run=False)


def _cli(args: list[str], cls: type = None, **kwargs) -> "ManipredCLI":
    _quiet_lightning()
    return (cls or ManipredCLI)(
        args=args,
        datamodule_class=SequenceDataModule,
        subclass_mode_model=True,
        seed_everything_default=0,
        save_config_callback=ConfigToLoggers,
        save_config_kwargs={"overwrite": True},
        trainer_defaults={"default_root_dir": "runs/default", "enable_model_summary": False,
                          "log_every_n_steps": 1, "num_sanity_val_steps": 0,
                          "enable_progress_bar": sys.stderr.isatty(), "deterministic": True,
                          "enable_autolog_hparams": False},
        auto_configure_optimizers=False,
        # allow_abbrev=False: a misspelled option that happens to be a prefix (--trainer.max_epoch) is an error,
        # not silently another option
        parser_kwargs={"exit_on_error": False, "allow_abbrev": False,
                       **{c: {"exit_on_error": False, "allow_abbrev": False} for c in ("fit", "validate", "test", "predict")}},
        **kwargs,
    )


def tuning_settings(cfg) -> tuple:
    """(the decision spec fit tunes — the config's ``decision`` or the default rule —, its TuningConfig, the
    run's seed), as fit's tuning and lockstep's plan of the same inner folds both read them."""
    spec = _plain(cfg.get("decision")) if cfg.get("decision") is not None else DEFAULT
    tcfg = cfg.get("tuning")
    tcfg = tcfg if isinstance(tcfg, TuningConfig) else TuningConfig(**_plain(tcfg or {}))
    return spec, tcfg, seed_of(cfg)


def seed_of(cfg) -> int:
    """The config's ``seed_everything`` (0 where it is not a whole number)."""
    seed = cfg.get("seed_everything")
    return int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else 0
