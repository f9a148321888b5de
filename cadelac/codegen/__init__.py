"""Generated and hand-written C: the compile cache, and the kernels' sources as files.

* :mod:`~cadelac.codegen.build` — :class:`BuildOptions`; CasADi functions generated to C,
  compiled once and cached by a hash of everything the code depends on
  (:func:`load_or_build`), and plain C sources the same way (:func:`compile_c_library`).
* :mod:`~cadelac.codegen.split` — one generated file cut into units gcc compiles in parallel.
* :mod:`~cadelac.codegen.templates` — the shipped C sources (``c/``) and their rendering.
* :mod:`~cadelac.codegen.delan_kernel` — the residual DeLaN's C kernels for the MPC.

The fused LSTM kernel's source (``c/lstm_kernel.c``) lives here too; its torch driver is
:mod:`cadelac.dynamics.lstm_kernel`. Nothing here imports torch.
"""

from cadelac.codegen.build import (
    FAST_BUILD,
    BuildInfo,
    BuildOptions,
    CompilationError,
    compile_c_library,
    load_or_build,
)

__all__ = [
    "FAST_BUILD",
    "BuildInfo",
    "BuildOptions",
    "CompilationError",
    "compile_c_library",
    "load_or_build",
]
