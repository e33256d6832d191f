"""The seed paper's analyses as reusable functions (numpy/scipy/CasADi; no matplotlib)."""
from .bifurcation import (BifurcationPeaks, SpeedSweepPeaks, bifurcation_peaks, distinct_values, local_maxima,
                          speed_sweep_peaks)
from .kde import KdeResult, KdeWaterfall, gaussian_kernel, kde, kde_waterfall, silverman_bandwidth, triangular_kernel
from .lorenz84 import (LORENZ63_CLASSICAL, LORENZ84_CLASSICAL, Table1Parameters, check_vector_field, lorenz63,
                       lorenz84, rk4_step, simulate_autonomous, table1_parameters)
from .lyapunov import LyapunovSpectrum, lyapunov_exponents
from .spectra import AmplitudeSpectrum, amplitude_spectrum, road_temporal_frequency

__all__ = [
    "AmplitudeSpectrum", "amplitude_spectrum", "road_temporal_frequency",
    "KdeResult", "KdeWaterfall", "gaussian_kernel", "kde", "kde_waterfall", "silverman_bandwidth",
    "triangular_kernel",
    "LyapunovSpectrum", "lyapunov_exponents",
    "LORENZ63_CLASSICAL", "LORENZ84_CLASSICAL", "Table1Parameters", "check_vector_field", "lorenz63", "lorenz84",
    "rk4_step", "simulate_autonomous", "table1_parameters",
    "BifurcationPeaks", "bifurcation_peaks", "distinct_values", "local_maxima", "SpeedSweepPeaks",
    "speed_sweep_peaks",
]
