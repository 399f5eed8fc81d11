"""Sec 11 as a report: the real-time experiments against the KR C4 emulator (or bags recorded
at a real cell), Fig 14-18 and the claims C8, C9 — all from the bags.

``smvs reproduce --realtime`` runs the five real-time experiments below one after the other
(:func:`run_experiments`, each in real time, each logged to a bag) and draws the figures and
the claims from the bags (:func:`make_figure`, :func:`evaluate_claims`); ``smvs analyze``
draws the same figures from any real-time bags (:func:`roles_of`).

How a run ended decides what it measures (the summary's ``stop_kind``):

- ``completed``: measured over its duration;
- ``target_lost``: *ended early*, measured up to the stop, and said so in the figures and
  the claims;
- anything else (controller silent, RSI stopped by the controller, e.g. a machine stall; a
  joint limit; an internal error): *not measured*, with the reason; not a failed claim.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from ..bag.reader import BagData
from ..errors import InputError
from . import figures as fg

__all__ = [
    "CLAIMS",
    "DURATIONS_S",
    "EXPERIMENTS",
    "FIGURES",
    "RealtimeExperiment",
    "evaluate_claims",
    "make_figure",
    "roles_of",
    "run_experiments",
    "run_status",
]

JE = 0.3  # the signed Jacobian error of Sec 11.3 (65)
# Full durations: positioning converges within about 30 s at Ts = 0.1 s (README "Real time");
# the paper's tracking figures span 30 s.
DURATIONS_S = {"positioning": 45.0, "tracking": 30.0}


@dataclasses.dataclass(frozen=True)
class RealtimeExperiment:
    task: str  # positioning | tracking
    controller: str  # smc-acc | cont-vel
    je: float = 0.0

    @property
    def key(self) -> str:
        t = "pos" if self.task == "positioning" else "trk"
        je = f"-je{self.je:g}".replace(".", "p") if self.je else ""
        return f"rt-{t}-{self.controller}{je}"

    @property
    def text(self) -> str:
        je = f", je = {self.je:g}" if self.je else ""
        return f"{self.task} {self.controller}{je}"


POS = RealtimeExperiment("positioning", "smc-acc")
TRK = RealtimeExperiment("tracking", "smc-acc")
TRK_JE = RealtimeExperiment("tracking", "smc-acc", JE)
CONT = RealtimeExperiment("tracking", "cont-vel")
CONT_JE = RealtimeExperiment("tracking", "cont-vel", JE)
EXPERIMENTS = (POS, TRK, TRK_JE, CONT, CONT_JE)

FIGURES: dict[str, tuple[str, list[RealtimeExperiment]]] = {
    "fig14": (
        "Real-time positioning, smc-acc: e_T, e_R, commanded joint accelerations qdd_c, phi_a",
        [POS],
    ),
    "fig15": (
        "Real-time positioning, smc-acc: marker paths in the image plane; 3D camera path "
        "beside the straight segment from its first to its last position",
        [POS],
    ),
    "fig16": ("Real-time tracking, smc-acc: joint speeds qd, phi_a, e_T, e_R", [TRK]),
    "fig17": ("Real-time tracking, smc-acc: the 3D circular camera path", [TRK]),
    "fig18": (
        "Real-time tracking: e of the SMC (smc-acc) and of its continuous equivalent "
        f"(cont-vel), without and with je = {JE:g}",
        [TRK, TRK_JE, CONT, CONT_JE],
    ),
}

CLAIMS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "C8": (
        "real positioning: e_T,i < 5 mm, e_R,i < 0.002 rad with Ts = 0.1 s and noisy vision",
        "Sec 11.2, Fig 14",
        ("fig14",),
    ),
    "C9": (
        "real tracking with je = 0.3: SMC < 0.010 m, 0.020 rad; continuous up to 0.015 m, "
        "0.047 rad",
        "Sec 11.3, Fig 18",
        ("fig18",),
    ),
}


@cache
def thresholds() -> dict[str, dict[str, Any]]:
    """C8 and C9 as data/reference/paper_claims.yaml states them (the paper's numbers)."""
    import yaml

    from ..config import data_dir

    data = yaml.safe_load((data_dir() / "reference" / "paper_claims.yaml").read_text())
    return {k: dict(data[k]) for k in ("C8", "C9")}


# ----------------------------------------------------------------------------- running


def run_experiments(
    exps: Sequence[RealtimeExperiment],
    bag_dir: Path,
    duration_s: float | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict[str, Any]:
    """Run each experiment in real time against the emulator (one after the other), logging
    it to ``bag_dir/<key>.mcap``. ``duration_s`` overrides :data:`DURATIONS_S`. Returns
    ``{"paths": {key: bag}, "summaries": {key: summary}, "wall_s": {key: s}}``."""
    from ..runtime.runner import load_realtime, run_realtime

    paths: dict[str, str] = {}
    summaries: dict[str, dict[str, Any]] = {}
    walls: dict[str, float] = {}
    for i, x in enumerate(exps):
        cfg = dataclasses.replace(load_realtime(x.task), controller=x.controller, je=x.je)
        dur = duration_s if duration_s is not None else DURATIONS_S[x.task]
        bag = Path(bag_dir) / f"{x.key}.mcap"
        what = f"real time {i + 1}/{len(exps)}: {x.text}"
        if progress:
            progress(0, 100, what)

        def tick(t: float, d: float, what: str = what) -> None:
            if progress:
                progress(round(100 * t / max(d, 1e-9)), 100, what)

        t0 = time.perf_counter()
        summaries[x.key] = run_realtime(cfg, "sim", duration_s=dur, log=bag, progress=tick)
        walls[x.key] = time.perf_counter() - t0
        paths[x.key] = str(bag)
        if progress:
            progress(100, 100, what)
    return {"paths": paths, "summaries": summaries, "wall_s": walls}


# ----------------------------------------------------------------------------- status


def run_status(b: BagData) -> dict[str, Any]:
    """How a real-time run ended: ``status`` completed | ended early | not measured, with
    the stop kind, reason, and the logged and planned durations (s)."""
    kind = b.summary.get("stop_kind")
    if kind in (None, "completed"):
        status = "completed"
    elif kind == "target_lost":
        status = "ended early"
    else:
        status = "not measured"
    return {
        "status": status,
        "stop_kind": kind,
        "stop_reason": b.summary.get("stop_reason"),
        "logged_s": fg.stop_time(b),
        "planned_s": fg.planned_duration(b),
        "bag": str(b.path),
    }


def _status_text(b: BagData) -> str:
    st = run_status(b)
    if st["status"] == "completed":
        return f"completed ({st['logged_s']:.1f} s logged)"
    return fg.stop_note(b)


# ----------------------------------------------------------------------------- figures


def _title(fid: str) -> str:
    return f"{fid.replace('fig', 'Fig ')}: {FIGURES[fid][0]}"


def make_figure(fid: str, bags: Sequence[BagData], path: Path) -> Path:
    """Fig 14-18 from its runs' bags, in :data:`FIGURES`' order (Fig 18: smc-acc, smc-acc
    with je, cont-vel, cont-vel with je)."""
    title = _title(fid)
    if fid == "fig14":
        return fg.columns_figure(bags[:1], ["e_t", "e_r", "command", "phi"], path, title)
    if fid == "fig15":
        return fg.paths_figure(bags[0], path, title)
    if fid == "fig16":
        return fg.columns_figure(bags[:1], ["cmd_int", "phi", "e_t", "e_r"], path, title)
    if fid == "fig17":
        return fg.path3d_figure(bags[0], path, title)
    if fid == "fig18":
        if len(bags) != 4:
            raise InputError(f"fig18 needs 4 tracking runs, got {len(bags)}")
        return fg.columns_figure(list(bags), ["e_t", "e_r"], path, title, sharey="row")
    raise InputError(f"unknown real-time figure id {fid!r}")


def figures_for(b: BagData) -> list[str]:
    """The per-run figures a real-time bag makes, by its task."""
    if b.task == "positioning":
        return ["fig14", "fig15"]
    if b.task == "tracking":
        return ["fig16", "fig17"]
    return []


def roles_of(bags: Sequence[BagData]) -> tuple[dict[str, BagData], list[str]]:
    """Which real-time bags play which experiment of :data:`EXPERIMENTS` (by the recorded
    task, controller and je); a role with two candidates is left out, with a note. Returns
    (``{key: bag}``, notes)."""
    found: dict[str, list[BagData]] = {}
    for b in bags:
        if b.clock != "system":
            continue
        x = RealtimeExperiment(b.task, b.controller, fg.realtime_je(b))
        found.setdefault(x.key, []).append(b)
    roles: dict[str, BagData] = {}
    notes = []
    for key, bs in found.items():
        if len(bs) == 1:
            roles[key] = bs[0]
        else:
            names = ", ".join(b.path.name for b in bs)
            notes.append(f"{key}: {len(bs)} bags ({names}); give one")
    return roles, notes


# ----------------------------------------------------------------------------- claims


def _max_abs(b: BagData, sl: slice, window_s: float | None = None) -> float:
    e = b.e
    if window_s is not None:
        e = e[b.t_s >= b.t_s[-1] - window_s + 1e-9]
    return float(np.abs(e[:, sl]).max())


T_SL, R_SL = slice(0, 3), slice(3, 6)


def claim_record(
    table: dict[str, tuple[str, str, tuple[str, ...]]],
    cid: str,
    measured: dict[str, Any],
    threshold: str,
    ok: bool | None,
    **extra: Any,
) -> dict[str, Any]:
    """One entry of claims.json: the claim's text and where the paper has it (from
    ``table``), what we measured, the threshold and the verdict (None: not measured)."""
    text, paper, _ = table[cid]
    return {
        "id": cid,
        "claim": text,
        "paper": paper,
        **({"paper_values": extra.pop("paper_values")} if "paper_values" in extra else {}),
        "measured": measured,
        "threshold": threshold,
        "pass": ok,
        **extra,
    }


def _claim(
    cid: str,
    measured: dict[str, Any],
    threshold: str,
    ok: bool | None,
    paper_values: str,
    verdict: str,
    runs: dict[str, Any],
) -> dict[str, Any]:
    return claim_record(
        CLAIMS, cid, measured, threshold, ok, paper_values=paper_values, verdict=verdict, runs=runs
    )


def _c8(b: BagData) -> dict[str, Any]:
    th = thresholds()["C8"]
    lim_t, lim_r = float(th["e_t_final_max_m"]), float(th["e_r_final_max_rad"])
    win = float(th["final_window_s"])
    st = run_status(b)
    threshold = (
        f"positioning smc-acc, over the last {win:g} s of the run (its final error): "
        f"max |e_T,i| < {lim_t * 1e3:g} mm and max |e_R,i| < {lim_r * 1e3:g} mrad"
    )
    paper_values = f"e_T,i < {lim_t * 1e3:g} mm, e_R,i < {lim_r * 1e3:g} mrad (Sec 11.2)"
    runs = {POS.key: st}
    if st["status"] == "not measured":
        why = f"not measured: {fg.stop_note(b)}"
        return _claim("C8", {}, threshold, None, paper_values, why, runs)
    et, er = _max_abs(b, T_SL, win), _max_abs(b, R_SL, win)
    measured = {
        "final max |e_T,i| (m)": et,
        "final max |e_R,i| (rad)": er,
        "final window (s)": win,
        "logged (s)": st["logged_s"],
    }
    ok = et < lim_t and er < lim_r
    if st["status"] == "ended early":
        verdict = f"fails: {fg.stop_note(b)}; the goal was not held to the end"
        ok = False
    else:
        verdict = (
            f"{'passes' if ok else 'fails'}: {et * 1e3:.2f} mm, {er * 1e3:.2f} mrad at the end "
            f"of {st['logged_s']:.1f} s"
        )
    return _claim("C8", measured, threshold, ok, paper_values, verdict, runs)


def _half(b: BagData, name: str) -> dict[str, Any]:
    st = run_status(b)
    out: dict[str, Any] = {"status": st["status"], "note": _status_text(b)}
    if st["status"] != "not measured":
        out["e_t"] = _max_abs(b, T_SL)
        out["e_r"] = _max_abs(b, R_SL)
    out["name"] = name
    return out


def _c9(roles: dict[str, BagData]) -> dict[str, Any]:
    th = thresholds()["C9"]
    st_, sr_ = float(th["smc_e_t_max_m"]), float(th["smc_e_r_max_rad"])
    ct_, cr_ = float(th["cont_e_t_max_m"]), float(th["cont_e_r_max_rad"])
    je = float(th["je"])
    grow = float(th["cont_growth_min"])
    paper_values = (
        f"je = {je:g}: SMC always below {st_ * 1e3:g} mm and {sr_ * 1e3:g} mrad; continuous "
        f"up to {ct_ * 1e3:g} mm and {cr_ * 1e3:g} mrad (about twice its error without je in "
        "translation, far more in rotation) (Sec 11.3)"
    )
    threshold = (
        f"smc-acc with je = {je:g}, over the whole run: max |e_T,i| < {st_ * 1e3:g} mm and max "
        f"|e_R,i| < {sr_ * 1e3:g} mrad, having run its full duration; cont-vel with je = "
        f"{je:g}: runs its full duration and both its max |e_T,i| and max |e_R,i| grow by at "
        f"least {grow:g}x over cont-vel without je (the paper: about 2x and 3x)"
    )
    halves = {
        x.key: _half(roles[x.key], x.text) for x in (TRK_JE, CONT_JE, TRK, CONT) if x.key in roles
    }
    runs = {k: run_status(roles[k]) for k in halves}
    measured: dict[str, Any] = {}
    for h in halves.values():
        if "e_t" in h:
            measured[f"{h['name']}: max |e_T,i| (m)"] = h["e_t"]
            measured[f"{h['name']}: max |e_R,i| (rad)"] = h["e_r"]
        measured[f"{h['name']}: run"] = h["note"]
    c, c0 = halves[CONT_JE.key], halves.get(CONT.key, {})
    if "e_t" in c and "e_t" in c0:
        measured["cont-vel growth with je: e_T, e_R (x)"] = (
            f"{c['e_t'] / c0['e_t']:.2g}, {c['e_r'] / c0['e_r']:.2g}"
        )
    s = halves[TRK_JE.key]
    # the SMC half: inside the bound over its full duration
    if s["status"] == "not measured":
        smc_ok: bool | None = None
        smc_v = f"SMC half not measured ({s['note']})"
    else:
        inside = s["e_t"] < st_ and s["e_r"] < sr_
        smc_ok = inside and s["status"] == "completed"
        nums = f"{s['e_t'] * 1e3:.1f} mm, {s['e_r'] * 1e3:.1f} mrad"
        if s["status"] == "completed":
            smc_v = f"SMC half {'passes' if inside else 'fails'} ({nums} over the run)"
        else:
            smc_v = f"SMC half fails: {s['note']} ({nums} up to the stop)"
    # the continuous half: completes, and degrades with je by at least `grow` in e_T and e_R
    if c["status"] == "not measured" or c0.get("status", "not measured") == "not measured":
        cont_ok: bool | None = None
        why = c["note"] if c["status"] == "not measured" else c0.get("note", "no run")
        cont_v = f"continuous half not measured ({why})"
    else:
        g_t, g_r = c["e_t"] / c0["e_t"], c["e_r"] / c0["e_r"]
        done = c["status"] == "completed"
        cont_ok = done and g_t >= grow and g_r >= grow
        nums = f"{c['e_t'] * 1e3:.1f} mm, {c['e_r'] * 1e3:.1f} mrad"
        where = "over the run" if done else "up to its stop"
        cont_v = (
            f"continuous half {'passes' if cont_ok else 'fails'}: {nums} {where}, "
            f"{g_t:.2g}x and {g_r:.2g}x its errors without je (needs {grow:g}x; paper: up to "
            f"{ct_ * 1e3:g} mm, {cr_ * 1e3:g} mrad, about 2x and 3x)"
        )
        if not done:
            cont_v += f"; it did not run to its end: {c['note']}"
    if smc_ok is False or cont_ok is False:
        ok: bool | None = False
    elif smc_ok is None or cont_ok is None:
        ok = None
    else:
        ok = True
    return _claim("C9", measured, threshold, ok, paper_values, f"{smc_v}; {cont_v}", runs)


def evaluate_claims(roles: dict[str, BagData], fig_ids: Sequence[str]) -> list[dict[str, Any]]:
    """C8 (with fig14's run) and C9 (with fig18's four), from the bags."""
    out = []
    if "fig14" in fig_ids and POS.key in roles:
        out.append(_c8(roles[POS.key]))
    if "fig18" in fig_ids and all(x.key in roles for x in FIGURES["fig18"][1]):
        out.append(_c9(roles))
    return out


def runs_markdown(roles: dict[str, BagData], wall_s: dict[str, float] | None = None) -> str:
    """A table of the real-time runs from their bags: how each ended, lost frames, thread
    overruns and the emulator's own latest send (a machine stall shows there)."""
    lines = [
        "## Real-time runs (against the KR C4 emulator, or as recorded)",
        "",
        "| run | bag | ended | logged / planned (s) | lost frames | overruns vision / control "
        "| emulator send delay max (ms) | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for x in EXPERIMENTS:
        if x.key not in roles:
            continue
        b = roles[x.key]
        st, sm = run_status(b), b.summary
        ended = st["status"] if st["status"] == "completed" else f"**{_status_text(b)}**"
        w = f"{wall_s[x.key]:.1f}" if wall_s and x.key in wall_s else "-"
        delay = (sm.get("emulator") or {}).get("send_delay_ms", {}).get("max")
        lines.append(
            f"| {x.text} | {b.path.name} | {ended} | {st['logged_s']:.1f} / "
            f"{st['planned_s']:g} | {sm.get('vision_lost', '-')} | "
            f"{sm.get('overruns_vision', '-')} / {sm.get('overruns_control', '-')} | "
            f"{'-' if delay is None else f'{delay:.0f}'} | {w} |"
        )
    return "\n".join(lines) + "\n"
