"""Reference trajectories: excitation (Fourier), and task references."""

from cadelac.trajectories.excitation import (
    PAPER_COEFF_RANGE,
    ExcitationConfig,
    FourierTrajectory,
    sample_excitation,
)

__all__ = ["PAPER_COEFF_RANGE", "ExcitationConfig", "FourierTrajectory", "sample_excitation"]
