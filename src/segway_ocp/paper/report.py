"""The paper report's text (REPORT.md) and its JSON record, from the numbers and the claims' rows."""

from __future__ import annotations

from .claims import fmt
from .compute import Settings
from .seed import CITATION, DOI

__all__ = ["counts", "markdown"]


def counts(rows) -> dict:
    """Number of claims reproduced and differing."""
    n_ok = sum(r["verdict"] == "reproduced" for r in rows)
    return {"reproduced": n_ok, "differs": len(rows) - n_ok}


def _header(nums: dict, settings: Settings, rows) -> list[str]:
    c = counts(rows)
    p, x = nums["problem"], nums["cross_check"]
    quick = " --quick" if settings.name == "quick" else ""
    return [f"# The seed paper's claims against segway_ocp ({p['name']} problem, {settings.name} run)", "",
            f"Seed: {CITATION}, https://doi.org/{DOI}. Regenerate with "
            f"`python -m segway_ocp.paper --problem {p['name']}{quick}`.", "",
            f"**Verdicts: {c['reproduced']} reproduced, {c['differs']} differ** (of {len(rows)} claims).", "",
            f"Closed loop: {nums['controller']}. Tyre force: `road_force = \"{p['road_force']}\"` (SPEC section 2a). "
            f"Every run starts at x0 = [0, 0, theta0, v, 0, 0] (`controllers.start_state`, SPEC section 3a) with "
            f"theta0 = {nums['theta0_deg']:g} deg where a tilt is stated ("
            + ("at theta = 0 the road cannot excite pitch with this law)." if p["road_force"] == "vertical" else
               "with this law the road also reaches pitch through the wheel's horizontal force)."), "",
            f"Cross-check with `python -m segway_ocp.lqr --problem {p['name']} --seed {x['seed']}` (class "
            f"{x['road']}, {x['speed_kmh']:g} km/h, {x['duration_s']:g} s, {x['controller']}, theta0 = "
            f"{x['theta0_deg']:g} deg, dt = {x['dt_s']:g} s): **y RMS {x['y_rms_m']:.6g} m**, max |theta| "
            f"{x['max_abs_theta_deg']:.6g} deg{', fell' if x['fell'] else ''}.", ""]


def _claims_table(rows) -> list[str]:
    out = ["| # | where | seed's claim | seed | segway_ocp | verdict | why |", "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        cells = [str(i), r["where"], r["claim"], r["seed"], r["ours"], f"**{r['verdict']}**", r["why"]]
        out.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return out


def _definitions(nums: dict, settings: Settings) -> list[str]:
    si = nums["indicator"]
    return ["", "## Definitions", "",
            "- **Stability indicator** (`analysis.stability_indicator`): " + si["definition"],
            f"  Runs: {si['duration_s']:g} s, fitted window from {si['t_start_s']:g} s, road: {si['road']}.",
            "- **Lyapunov function**: V = T + U + tyre spring energy (`model.energy`), dV/dt by automatic "
            "differentiation along the run; in contact dV/dt = P_in - c delta_dot^2"
            + (" + F_c yr' xdot (with the vertical law the road does work on the tyre)."
               if nums["problem"]["road_force"] == "vertical" else " (with the gradient law the road does no work)."),
            "- **Lyapunov exponents**: Benettin's method (`analysis.lyapunov`) on the continuous closed loop with the "
            "clock as a state (`analysis.closed_loop.closed_loop_field`), road "
            f"{nums['lyapunov']['road']}; the clock's exact 0 is removed. The tangent frame is orthonormalised in "
            "the real modal coordinates of the closed loop linearised at upright, so even the lightly damped tyre "
            "pair converges within seconds; 'spread' is the range of lambda1's running estimate over the second "
            "half.",
            "- **Spectra**: one-sided, amplitude-correct DFT of the whole record (seed Eq. 26), mean removed; "
            "y with a Hann window (its record is dominated by sub-0.1 Hz motion, whose rectangular-window leakage "
            "would swamp 2-25 Hz), theta plain (a transient that has died out by the record's end).",
            f"- **Densities**: triangular kernel and Silverman's bandwidth (seed Eqs. 29-31); waterfall windows "
            f"{settings.kde_window:g} s every {settings.kde_step:g} s.",
            "- **Fig. 10**: textbook Lorenz-84, others at (0.25, 4, 8, 1), peaks of z after "
            f"{settings.lorenz_transient:g} time units ({settings.lorenz_values} values per panel); 'chaotic' means "
            "more than 16 distinct peak values."]


def _tables(nums: dict) -> list[str]:
    si = nums["indicator"]
    out = ["", "## Closed-loop Lyapunov exponents on the sine road [1/s]", "",
           "| speed [m/s] | exponents (descending) | spread of lambda1 | linearised closed loop, Re |",
           "|---|---|---|---|"]
    for r in nums["lyapunov"]["rows"]:
        out.append(f"| {r['speed_m_s']:.3g} | {', '.join(fmt(v) for v in r['exponents'])} | "
                   f"{fmt(r['spread'][0])} | {', '.join(fmt(v) for v in r['linear_real_parts'])} |")
    deltas = list(si["deltas"])
    out += ["", "## Stability indicator sigma [1/s] against speed", "",
            "| speed [m/s] | " + " | ".join(f"Delta = {d:g}" for d in deltas)
            + " | max dV/dt [W] | energy injected [J] | dV/dt > 0 [% of samples] |",
            "|---" * (len(deltas) + 4) + "|"]
    j0 = deltas.index(0.0) if 0.0 in deltas else 0
    for j, v in enumerate(si["speeds"]):
        out.append(f"| {v:g} | " + " | ".join(fmt(si["sigma"][i][j], 4) for i in range(len(deltas)))
                   + f" | {fmt(si['vdot_max'][j0][j])} | {fmt(si['energy_injected_J'][j0][j])}"
                   + f" | {fmt(100 * si['vdot_positive_fraction'][j0][j])} |")
    return out


def markdown(nums: dict, settings: Settings, rows, timings: dict, files) -> str:
    """REPORT.md: header with the verdict counts and the cross-check, the claims, definitions, tables, files.

    Parameters
    ----------
    nums : dict
        ``compute.collect_numbers``.
    settings : Settings
    rows : list of dict
        ``claims.evaluate(nums)``.
    timings : dict
        Wall time per stage [s].
    files : list of str
        Figure file names.
    """
    total = sum(timings.values())
    lines = _header(nums, settings, rows) + _claims_table(rows) + _definitions(nums, settings) + _tables(nums)
    lines += ["", "## Figures", ""] + [f"- `{f}`" for f in files]
    lines += ["", "## Run", "", f"Settings: {settings.name}. Wall time {total:.1f} s (each stage includes drawing "
              "its figures): " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + ".", ""]
    return "\n".join(lines)
