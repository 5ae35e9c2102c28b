"""The one table of parameters: name, unit, default, valid range and where each comes from.

Every parameter that a user can set -- in the library, on the command line, in the page or in
an experiment preset -- has one row here. Library classes take their defaults and their
validation from this table; an interface that accepts less than the library does (the page's
sliders, a CLI flag) writes that as an explicit :meth:`Param.narrow` of the row, never as a
second literal range.

Two quantities the paper and the literature both call lambda get distinct names here:
``length_scale`` is the decay length of the escape velocity, Eq. (18) (symbol lambda in the
results), and ``damping`` is the largest damping of the pseudo-inverse near a singularity
(symbol mu; the value used each step is reported as ``damping2`` = mu^2).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from robot.errors import InvalidParameter, check_range


@dataclass(frozen=True)
class Param:
    """One row of the table.

    Attributes:
        name: Field name in the library (and the CLI flag, with ``-`` for ``_``).
        unit: Unit as printed in messages and labels ("" for a pure number).
        default: Default value (the paper's where it gives one).
        lo, hi: Valid closed range; ``lo`` is excluded when ``lo_open``.
        lo_open: Whether ``lo`` itself is invalid (a gain that must be positive).
        source: Where the default comes from: the paper's section or equation, or "ours"
            with the reason.
        doc: One line on what it is.
    """

    name: str
    unit: str
    default: float
    lo: float
    hi: float
    source: str
    doc: str
    lo_open: bool = False

    def check(self, value: float, label: str | None = None) -> float:
        """``float(value)`` or :class:`InvalidParameter` naming the parameter and its range."""
        return check_range(label or self.name, value, self.lo, self.hi, lo_open=self.lo_open, unit=self.unit)

    def narrow(self, lo: float | None = None, hi: float | None = None) -> Param:
        """The same row with a range inside this one (for an interface that accepts less).

        Raises:
            InvalidParameter: the narrowed range is not inside the table's.
        """
        new_lo = self.lo if lo is None else float(lo)
        new_hi = self.hi if hi is None else float(hi)
        if new_lo < self.lo or new_hi > self.hi or new_lo > new_hi:
            raise InvalidParameter(
                f"{self.name}: range [{new_lo:g}, {new_hi:g}] is not inside the table's [{self.lo:g}, {self.hi:g}]"
            )
        return replace(self, lo=new_lo, hi=new_hi, lo_open=self.lo_open and new_lo == self.lo)


_ROWS = (
    # ---------------------------------------------------------------- controller, Eq. (11)-(13)
    Param("kp", "1/s^2", 200.0, 0.0, 1e6, "paper, section 6.2", "position gain K_p of Eq. (11)", lo_open=True),
    Param("kv", "1/s", 200.0, 0.0, 1e5, "paper, section 6.2", "velocity gain K_v of Eq. (11)", lo_open=True),
    Param("kn", "1/s", 170.0, 0.0, 1e5, "paper, section 6.2", "null-space gain K_N of Eq. (13)"),
    Param(
        "damping",
        "m",
        0.05,
        0.0,
        1.0,
        "ours: the paper's J+ is undamped",
        "largest damping mu of the pseudo-inverse, reached at a singularity",
    ),
    Param(
        "sigma_threshold",
        "m",
        0.02,
        0.0,
        1.0,
        "ours",
        "smallest singular value of J below which the damping ramps in",
    ),
    Param(
        "limit_margin",
        "rad",
        0.017453292519943295,
        0.0,
        0.5,
        "ours: about 1 deg",
        "margin inside each position limit that the limits keep free",
    ),
    Param(
        "max_joint_acceleration",
        "rad/s^2",
        20.0,
        0.0,
        1e4,
        "ours",
        "joint acceleration bound of the limits (and the braking distance it gives)",
        lo_open=True,
    ),
    Param(
        "dt",
        "s",
        1e-3,
        0.0,
        0.05,
        "ours: 1 kHz fixed step (README, model readings)",
        "fixed simulation step",
        lo_open=True,
    ),
    # ---------------------------------------------------------------- objectives, Eq. (16)-(18)
    Param("v_m", "m/s", 20.0, 0.0, 1000.0, "paper, section 6.2", "maximum escape speed v_m of Eq. (18)"),
    Param(
        "length_scale",
        "m",
        1.0,
        0.0,
        100.0,
        "paper writes exp(-d): 1 m with d in metres",
        "decay length lambda of the escape velocity, Eq. (18)",
        lo_open=True,
    ),
    Param("v_ref", "m/s", 1.0, 0.0, 1000.0, "ours", "escape speed at the reference distance d_ref"),
    Param("d_ref", "m", 0.1, 0.0, 10.0, "ours", "reference distance of v_ref"),
    Param("gain", "", 1.0, 0.0, 1e6, "paper, Eq. (16): k, not given", "gain k of a distance objective, Eq. (16)"),
    Param("d_min", "m", 1e-3, 0.0, 1.0, "ours", "distance below which 1/d^2 is held constant", lo_open=True),
    Param(
        "self_influence",
        "m",
        0.05,
        0.0,
        10.0,
        "ours: the paper has no self-collision term",
        "distance within which a self-collision pair pushes (faded in as (1 - d/d_s)^2; 0: counted only)",
    ),
    Param(
        "match_distance",
        "m",
        0.1,
        0.0,
        10.0,
        "ours: the server's and bench's rule for baseline gains",
        "distance at which a baseline asks for the escape velocity's speed",
        lo_open=True,
    ),
    # ---------------------------------------------------------------- control-barrier QP (robot.qp)
    Param(
        "cbf_k1",
        "1/s",
        20.0,
        0.0,
        1e4,
        "ours: p1 + p2 with p1 = p2 = 10/s (critically damped)",
        "damping k1 of the barrier d_dd + k1 d_dot + k2 (d - d_safe) >= 0",
        lo_open=True,
    ),
    Param(
        "cbf_k2",
        "1/s^2",
        100.0,
        0.0,
        1e6,
        "ours: p1 p2 with p1 = p2 = 10/s",
        "stiffness k2 of the barrier d_dd + k1 d_dot + k2 (d - d_safe) >= 0",
        lo_open=True,
    ),
    Param("d_safe", "m", 0.03, 0.0, 1.0, "ours", "clearance the barrier keeps between a link and an obstacle"),
    Param(
        "cbf_influence",
        "m",
        0.3,
        0.0,
        10.0,
        "ours",
        "distance within which a link-obstacle pair enters the QP as a barrier row",
        lo_open=True,
    ),
    Param(
        "task_weight",
        "kg",
        1e4,
        0.0,
        1e9,
        "ours: the task far above the self-motion, as a task-priority QP would rank it",
        "weight of the tip's acceleration error in the QP's cost, beside the M-weighted change",
    ),
    Param(
        "slack_weight",
        "N·m·s^2/m",
        1e4,
        0.0,
        1e9,
        "ours",
        "linear penalty on the slack that relaxes the barriers when no command meets them all",
        lo_open=True,
    ),
    # ---------------------------------------------------------------- task and scene
    Param(
        "task_speed",
        "m/s",
        0.06,
        0.0,
        2.0,
        "ours: reading of Fig. 11 (README, model readings)",
        "cruise speed of the line task",
        lo_open=True,
    ),
    Param("duration", "s", 10.0, 0.0, 3600.0, "ours: 6.1 states no duration", "simulated time of a run", lo_open=True),
    Param("obstacle_coordinate", "m", 0.0, -100.0, 100.0, "ours", "one coordinate of an obstacle centre"),
    Param("obstacle_radius", "m", 0.0, 0.0, 10.0, "paper: point obstacles", "radius of a sphere obstacle"),
)

PARAMS: dict[str, Param] = {p.name: p for p in _ROWS}
"""Every parameter by name."""


def param(name: str) -> Param:
    """The row of ``name``.

    Raises:
        KeyError: no such parameter (a programming error, not user input).
    """
    return PARAMS[name]


def default(name: str) -> float:
    """Default value of ``name``."""
    return PARAMS[name].default


def table_markdown() -> str:
    """The table as Markdown (for the docs)."""
    lines = ["| name | unit | default | range | source | what |", "|---|---|---|---|---|---|"]
    for p in _ROWS:
        left = "(" if p.lo_open else "["
        lines.append(f"| `{p.name}` | {p.unit} | {p.default:g} | {left}{p.lo:g}, {p.hi:g}] | {p.source} | {p.doc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m robot.params > docs/PARAMETERS.md
    print(
        "# Parameters\n\nThe one table of `robot/params.py` (regenerate: `python -m robot.params > docs/PARAMETERS.md`)."
    )
    print("Interfaces that accept less (the page's sliders, a CLI flag) narrow these ranges explicitly.\n")
    print(table_markdown(), end="")
