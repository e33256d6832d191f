"""The seed paper: its citation and every number it publishes that the report checks, in one table.

Sozinando, Tchomeni & Alugongo, "Modelling Dynamic Parameter Effects in Designing Robust Stability Control
Systems for Self-Balancing Electric Segway on Irregular Stochastic Terrains", Physics 2025, 7(4), 46,
doi:10.3390/physics7040046. Its vehicle is the ``paper`` problem (``problems/paper.toml``); nothing here repeats
the vehicle's parameters, which the report always takes from the problem it runs.

Units: SI unless the key says otherwise (speeds in m/s, ``_kmh`` keys in km/h as the seed writes them).
"""

from __future__ import annotations

from types import MappingProxyType

__all__ = ["CITATION", "DOI", "SEED"]

#: The seed paper, as the report cites it.
CITATION = ("Sozinando, Tchomeni & Alugongo, \"Modelling Dynamic Parameter Effects in Designing Robust Stability "
            "Control Systems for Self-Balancing Electric Segway on Irregular Stochastic Terrains\", *Physics* 2025, "
            "7(4), 46")
DOI = "10.3390/physics7040046"

#: The seed's published numbers (read-only). Each entry names where it is published.
SEED = MappingProxyType({
    # Section 6: its road table, label -> Gd(n0) [m^3] (by ISO 8608 these are classes A, C and E)
    "road_gd0_m3": MappingProxyType({"A": 16e-6, "D": 256e-6, "H": 4096e-6}),
    # Figs. 4-7: the speeds of its closed-loop runs [km/h]
    "speeds_kmh": (10.0, 20.0, 30.0, 40.0),
    # Fig. 3: road elevations ("within the order of 1e-3 m", "approaching about 0.04 m", "up to 0.20 m") [m]
    "fig3_elevation_m": MappingProxyType({"A": 1e-3, "D": 0.04, "H": 0.20}),
    # Fig. 4a: initial transient of y "about 3e-3 m", decaying "within about the first second"
    "fig4_y_transient_m": 3e-3,
    "fig4_y_decay_s": 1.0,
    # Fig. 4a: steady y oscillation "below the order of 1e-3 m"
    "fig4_y_steady_m": 1e-3,
    # Fig. 4: the pitch transient decays in about a second [s]
    "fig4_theta_decay_s": 1.0,
    # Fig. 5a: resonant peaks of y in 2-25 Hz, the largest approaching 11e-3 m at 30-40 km/h; inset 12-25 Hz
    "fig5_y_band_hz": (2.0, 25.0),
    "fig5_y_peak_m": 11e-3,
    "fig5_y_inset_hz": (12.0, 25.0),
    # Fig. 5b: dominant pitch frequencies 2-5 Hz, peaks 0.016 rad at low speed and almost 0.04 rad at 30-40 km/h
    "fig5_theta_band_hz": (2.0, 5.0),
    "fig5_theta_peak_low_rad": 0.016,
    "fig5_theta_peak_high_rad": 0.04,
    # Fig. 7: maximum density of y [1/m]: about 900 at 10 km/h, under 900 at 20 km/h, about 820 at 30 km/h
    "fig7_density_10kmh": 900.0,
    "fig7_density_20kmh_max": 900.0,
    "fig7_density_30kmh": 820.0,
    # Fig. 8a: saddle-node bifurcation at about 18.5 m/s; Fig. 8b: critical velocity 19.165 m/s
    "saddle_node_m_s": 18.5,
    "critical_m_s": 19.165,
    # Fig. 9: ranges of the "Lorenz-like" system's y and theta (z)
    "fig9_y_range": (-20.0, 30.0),
    "fig9_theta_range": (8.0, 50.0),
    # Fig. 10: the swept ranges of a, b, F and G
    "fig10_ranges": MappingProxyType({"a": (8.0, 40.0), "b": (0.5, 3.0), "F": (1.0, 1.5), "G": (-2.8, 2.8)}),
})
