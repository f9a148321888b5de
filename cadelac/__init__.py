"""CaDeLaC: context-aware residual Deep Lagrangian Networks for model predictive control."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cadelac")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+local"

__all__ = ["__version__"]
