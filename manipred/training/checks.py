"""Checks of a parsed Lightning config that need more than its types, run before anything is trained or read:
values a component rejects (built once, then thrown away) and a fit that would train nothing."""
from __future__ import annotations

from typing import Any

from manipred.core.errors import ConfigError
from manipred.core.registry import import_path, plain
from manipred.decision import build


def check_values(cfg) -> None:
    """Dry-build what can be built without data (the model's parts through its class's ``check_values(init_args,
    where)``, and the decision rule), so a value a constructor rejects fails in one line naming its key."""
    model = plain(cfg.get("model")) if "model" in cfg else None
    if isinstance(model, dict) and isinstance(model.get("class_path"), str):
        try:
            cls = import_path(model["class_path"])
        except ConfigError:
            cls = None  # jsonargparse has reported an unimportable class_path already
        hook = getattr(cls, "check_values", None)
        if callable(hook):
            hook(dict(model.get("init_args") or {}), "model.init_args")
    decision = cfg.get("decision") if "decision" in cfg else None
    if decision is not None:
        build(plain(decision), where="decision")


def trains_nothing(cfg) -> str | None:
    """The trainer setting by which a fit of ``cfg`` trains zero steps (``trainer.max_epochs 0``), or None."""
    trainer = plain(cfg.get("trainer") or {}) if "trainer" in cfg else {}
    for key in ("max_epochs", "max_steps", "limit_train_batches"):
        value: Any = trainer.get(key)
        if value is not None and not isinstance(value, bool) and value == 0:
            return f"trainer.{key} {value}"
    return None


def check_training(cfg, subcommand: str | None) -> None:
    """A fit (or a fit's instantiation, no subcommand) that would train nothing fails in one line, since its
    metrics would look like a result; ``eval_untrained: true`` asks for exactly that."""
    if subcommand not in ("fit", None):
        return
    zero = trains_nothing(cfg)
    if zero is not None and not cfg.get("eval_untrained"):
        raise ConfigError(f"{zero}: fit would train nothing and score the initial weights as if trained; set it "
                          f"above 0, or --eval_untrained true to evaluate the untrained weights on purpose")


def untrained(cfg, subcommand: str | None) -> bool:
    """Whether this run's results are of untrained weights (a fit with nothing to train, asked for)."""
    return subcommand == "fit" and trains_nothing(cfg) is not None and bool(cfg.get("eval_untrained"))
