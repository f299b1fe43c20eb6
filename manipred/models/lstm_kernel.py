"""The compiled stacked LSTM and GRU recurrences and first layer (``lstm_kernel.cpp``), built once per machine at
first use.

``kernel()`` returns the module, or None when it cannot be built (no C++ compiler, a build error), torch
exports no BLAS ``sgemm_`` for it to call, or ``MANIPRED_LSTM_KERNEL=0`` is set; then no model trains in
lockstep and the encoders train through ``nn.LSTM``/``nn.GRU`` (``why()`` says which case). The build (~1 min: torch's headers) goes to torch's
extension folder (``TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``), keyed by the source, the
torch version and this CPU's instruction set (``-march=native``), and is reused from then on.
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

    flags = ""
    try:
        flags = next((ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), "")
    except OSError:
        pass
    key = "|".join([SOURCE.read_text(), torch.__version__, platform.machine(), flags])
    return "manipred_lstm_" + hashlib.sha1(key.encode()).hexdigest()[:12]


def _source_in(build: Path) -> Path:
    """The kernel's source copied into its build folder, and compiled from there. The folder is named by the
    source's content (``_name``), so every checkout and install of the same source builds the same file: the
    build is reused. Compiled from each checkout's own path, ninja rebuilt it (about 45 s) whenever a process
    from another checkout had built it last."""
    source = build / SOURCE.name
    if not source.exists():  # same folder name = same content; written whole (temp file, then rename)
        tmp = source.with_name(f"{source.name}.{os.getpid()}.tmp")
        tmp.write_text(SOURCE.read_text())
        os.replace(tmp, source)
    return source


def kernel():
    """The built extension (``forward``, ``backward``, ``gru_forward``, ``gru_backward``, ``rows_forward``,
    ``rows_backward``), or None: use the Python code."""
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
            print("lockstep: building the LSTM kernel for this machine (once, about a minute)", file=sys.stderr, flush=True)
        source = _source_in(build)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mod = cpp_extension.load(name=name, sources=[str(source)], verbose=False,
                                     extra_cflags=["-O3", "-ffast-math", "-march=native", "-fopenmp"])
        if mod.has_blas():
            _state["mod"] = mod
        else:
            _state["why"] = "this torch exports no BLAS sgemm_ for the kernel"
            print(f"lockstep: {_state['why']}: lockstep is off and the encoders train through nn.LSTM/nn.GRU", file=sys.stderr, flush=True)
    except Exception as e:  # no compiler, no headers, a build error: the Python loop computes the same
        msg = " ".join(str(e).split())[:200]
        _state["why"] = f"the LSTM kernel could not be built ({type(e).__name__}: {msg})"
        print(f"lockstep: {_state['why']}: lockstep is off and the encoders train through nn.LSTM/nn.GRU", file=sys.stderr, flush=True)
    return _state["mod"]


def why() -> str | None:
    """Why ``kernel()`` is None (after it was called), or None when it is not."""
    return _state.get("why")
