"""The compiled stacked LSTM and GRU recurrences and first layer (``lstm_kernel.cpp``), built once per machine
into torch's extension folder, keyed by the source, torch version and CPU flags (``-march=native``).
Without it (no compiler, no BLAS ``sgemm_``, ``MANIPRED_LSTM_KERNEL=0``) nothing trains in lockstep (``why()``).
"""
from __future__ import annotations

import hashlib
import os
import platform
import sys
from pathlib import Path

SOURCE = Path(__file__).with_name("lstm_kernel.cpp")
_state: dict = {}


def _name() -> str:
    import torch

    try:
        flags = next((ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), "")
    except OSError:
        flags = ""
    key = "|".join([SOURCE.read_text(), torch.__version__, platform.machine(), flags])
    return "manipred_lstm_" + hashlib.sha1(key.encode()).hexdigest()[:12]


def _source_in(build: Path) -> Path:
    """The source copied into its build folder (named by its content), so every checkout reuses one build."""
    source = build / SOURCE.name
    if not source.exists():  # same folder name = same content; written whole (temp file, then rename)
        tmp = source.with_name(f"{source.name}.{os.getpid()}.tmp")
        tmp.write_text(SOURCE.read_text())
        os.replace(tmp, source)
    return source


def kernel():
    """The built extension (``forward``, ``backward``, ``gru_*``, ``rows_*``), or None."""
    if "mod" in _state:
        return _state["mod"]
    _state["mod"] = None
    if os.environ.get("MANIPRED_LSTM_KERNEL", "1") == "0":
        _state["why"] = "MANIPRED_LSTM_KERNEL=0"
        return None
    try:
        import logging
        import warnings

        # its import logs "No CUDA runtime is found, using CUDA_HOME=..." on a CPU machine: not the user's concern
        log = logging.getLogger("torch.utils.cpp_extension")
        level = log.level
        log.setLevel(logging.ERROR)
        try:
            from torch.utils import cpp_extension
        finally:
            log.setLevel(level)

        name = _name()
        build = Path(cpp_extension._get_build_directory(name, verbose=False))
        if not any(build.glob("*.so")):
            print("lockstep: building the LSTM kernel for this machine (once, about a minute)", file=sys.stderr,
                  flush=True)
        source = _source_in(build)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mod = cpp_extension.load(name=name, sources=[str(source)], verbose=False,
                                     extra_cflags=["-O3", "-ffast-math", "-march=native", "-fopenmp"])
        if mod.has_blas():
            _state["mod"] = mod
            return mod
        _state["why"] = "this torch exports no BLAS sgemm_ for the kernel"
    except Exception as e:  # no compiler, no headers, a build error: the Python loop computes the same
        msg = " ".join(str(e).split())[:200]
        _state["why"] = f"the LSTM kernel could not be built ({type(e).__name__}: {msg})"
    print(f"lockstep: {_state['why']}: lockstep is off and the encoders train through nn.LSTM/nn.GRU", file=sys.stderr,
          flush=True)
    return None


def why() -> str | None:
    """Why ``kernel()`` is None (after it was called), or None when it is not."""
    return _state.get("why")
