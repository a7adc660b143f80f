"""The Scenario: everything one run needs, validated, with bounds on every number.

A Scenario is plain data (pydantic, JSON round-trip). :func:`sim_core.compiled.compile_scenario`
turns it into the flat parameter vector and table the compiled right-hand side reads
(:mod:`sim_core.layout`).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Self, Union, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from sim_core import layout as L
from sim_core._types import FloatArray

#: the sparsest record grid a run may ask, Hz: a run of ``duration`` seconds has at least
#: that many rows, so its metrics and its stream have something to show
MIN_RECORD_RATE = 1.0


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _f(default: float, ge: float | None, le: float, doc: str, gt: float | None = None) -> float:
    """A bounded float field with its unit and meaning in the description.

    Typed as its default, as pydantic types ``Field`` itself, so ``x: float = _f(...)`` checks.
    """
    if gt is not None:
        return Field(default, gt=gt, le=le, description=doc)
    return Field(default, ge=ge, le=le, description=doc)


#: a planar coordinate, m (finite, within +-1e5)
Coord = Annotated[float, Field(ge=-1e5, le=1e5)]
Point = tuple[Coord, Coord]


# --- vehicle --------------------------------------------------------------------------


class Vehicle(_Model):
    """Plant parameters, Section 4 (Cui et al.). d_jj = linear + quadratic |.|."""

    m11: float = _f(200.0, None, 1e5, "surge inertia incl. added mass, kg", gt=0)
    m22: float = _f(250.0, None, 1e5, "sway inertia incl. added mass, kg", gt=0)
    m33: float = _f(80.0, None, 1e5, "yaw inertia incl. added inertia, kg m^2", gt=0)
    d11_linear: float = _f(70.0, 0, 1e5, "surge linear damping -X_u, kg/s")
    d11_quadratic: float = _f(100.0, 0, 1e5, "surge quadratic damping -X_u|u|, kg/m")
    d22_linear: float = _f(100.0, 0, 1e5, "sway linear damping -Y_v, kg/s")
    d22_quadratic: float = _f(200.0, 0, 1e5, "sway quadratic damping -Y_v|v|, kg/m")
    d33_linear: float = _f(50.0, 0, 1e5, "yaw linear damping -N_r, kg m^2/s")
    d33_quadratic: float = _f(100.0, 0, 1e5, "yaw quadratic damping -N_r|r|, kg m^2")
    mass_scale: tuple[
        Annotated[float, Field(ge=0.5, le=2.0)],
        Annotated[float, Field(ge=0.5, le=2.0)],
        Annotated[float, Field(ge=0.5, le=2.0)],
    ] = Field((1.0, 1.0, 1.0), description="factors on m11, m22, m33 (Case 2: 1.1 each)")


# --- reference ------------------------------------------------------------------------

Heading = Literal["tangent", "los"]
_HEADING_DOC = "psi_d: path tangent atan2(dy_d, dx_d) (default) or literal atan2(y_d, x_d)"


class PaperReference(_Model):
    """Eq. (48): x_d = speed t, y_d = amplitude sin(angular_rate t)."""

    kind: Literal["paper"] = "paper"
    speed: float = _f(0.5, -10, 10, "x_d rate, m/s")
    amplitude: float = _f(10.0, -1e3, 1e3, "y_d amplitude, m")
    angular_rate: float = _f(0.004 * math.pi, -10, 10, "y_d angular rate, rad/s")
    heading: Heading = Field("tangent", description=_HEADING_DOC)


class CircleReference(_Model):
    kind: Literal["circle"] = "circle"
    center: Point = Field((0.0, 0.0), description="centre, m")
    radius: float = _f(20.0, None, 1e4, "radius, m", gt=0)
    angular_rate: float = _f(0.025, -10, 10, "rad/s (speed = radius x rate)")
    phase: float = _f(-math.pi / 2, -2 * math.pi, 2 * math.pi, "angle at t = 0, rad")
    heading: Heading = Field("tangent", description=_HEADING_DOC)


class FigureEightReference(_Model):
    kind: Literal["figure-eight"] = "figure-eight"
    center: Point = Field((0.0, 0.0), description="centre, m")
    half_width_x: float = _f(30.0, None, 1e4, "x half-width, m", gt=0)
    half_width_y: float = _f(15.0, None, 1e4, "y half-width, m", gt=0)
    angular_rate: float = _f(0.02, -10, 10, "x_d = cx + Ax sin(w t), y_d = cy + Ay sin(2 w t); rad/s")
    heading: Heading = Field("tangent", description=_HEADING_DOC)


class LineReference(_Model):
    kind: Literal["line"] = "line"
    start: Point = Field((0.0, 0.0), description="position at t = 0, m")
    speed: float = _f(0.5, None, 10, "m/s", gt=0)
    course: float = _f(0.0, -2 * math.pi, 2 * math.pi, "direction of travel, rad")
    heading: Heading = Field("tangent", description=_HEADING_DOC)


class WaypointReference(_Model):
    kind: Literal["waypoints"] = "waypoints"
    points: list[Point] = Field(
        [(0.0, 0.0), (20.0, 10.0), (40.0, 0.0), (60.0, 10.0)],
        min_length=2,
        max_length=200,
        description="waypoints (x, y), m",
    )
    speed: float = _f(0.5, None, 10, "mean speed along the path, m/s", gt=0)
    heading: Heading = Field("tangent", description=_HEADING_DOC)

    @model_validator(mode="after")
    def _distinct(self) -> Self:
        pts = np.asarray(self.points)
        if np.any(np.hypot(*np.diff(pts, axis=0).T) < 1e-6):
            raise ValueError("points: consecutive waypoints must differ")
        return self


Reference = Annotated[
    Union[PaperReference, CircleReference, FigureEightReference, LineReference, WaypointReference],
    Field(discriminator="kind"),
]


# --- disturbance ----------------------------------------------------------------------


class NoDisturbance(_Model):
    kind: Literal["none"] = "none"


class Paper49Disturbance(_Model):
    """Eq. (49), Case 1: d = J^T(psi) f(t)."""

    kind: Literal["paper-49"] = "paper-49"
    scale: float = _f(1.0, 0, 100, "factor on f(t)")


class Paper50Disturbance(_Model):
    """Eq. (50), Case 2."""

    kind: Literal["paper-50"] = "paper-50"
    scale: float = _f(1.0, 0, 100, "factor on f(t)")


class CurrentDisturbance(_Model):
    """A uniform, constant earth-frame current acting through the damping."""

    kind: Literal["current"] = "current"
    speed: float = _f(0.2, 0, 3, "current speed, m/s")
    direction: float = _f(math.pi / 2, -2 * math.pi, 2 * math.pi, "direction it flows to, rad")


class GaussMarkovDisturbance(_Model):
    """A current whose earth-frame components are first-order Gauss-Markov processes."""

    kind: Literal["gauss-markov"] = "gauss-markov"
    mean_speed: float = _f(0.2, 0, 3, "mean current speed, m/s")
    mean_direction: float = _f(math.pi / 2, -2 * math.pi, 2 * math.pi, "mean direction, rad")
    sigma: float = _f(0.05, 0, 1, "stationary standard deviation per axis, m/s")
    time_constant: float = _f(30.0, None, 1e4, "correlation time, s", gt=0)
    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed")


Disturbance = Annotated[
    Union[NoDisturbance, Paper49Disturbance, Paper50Disturbance, CurrentDisturbance, GaussMarkovDisturbance],
    Field(discriminator="kind"),
]


# --- funnel ---------------------------------------------------------------------------


class FunnelAxis(_Model):
    """Bounds (7)-(8) of one error: -elow(t) < e < ebar(t)."""

    ebar0: float = _f(1.0, None, 1e3, "upper bound at t = 0", gt=0)
    ebar_inf: float = _f(0.1, None, 1e3, "upper bound as t -> inf", gt=0)
    elow0: float = _f(1.0, None, 1e3, "lower-bound magnitude at t = 0", gt=0)
    elow_inf: float = _f(0.1, None, 1e3, "lower-bound magnitude as t -> inf", gt=0)
    mu: float = _f(0.1, 0, 100, "decay rate, 1/s")

    @model_validator(mode="after")
    def _shrinks(self) -> Self:
        if self.ebar_inf > self.ebar0:
            raise ValueError(f"ebar_inf ({self.ebar_inf}) must be <= ebar0 ({self.ebar0})")
        if self.elow_inf > self.elow0:
            raise ValueError(f"elow_inf ({self.elow_inf}) must be <= elow0 ({self.elow0})")
        return self


class Funnel(_Model):
    """The paper's prescribed boundaries (Section 4.1), m, m, rad."""

    x: FunnelAxis = FunnelAxis(ebar0=1.0, ebar_inf=0.1, elow0=3.0, elow_inf=0.1, mu=0.1)
    y: FunnelAxis = FunnelAxis(ebar0=3.0, ebar_inf=0.1, elow0=1.0, elow_inf=0.1, mu=0.1)
    psi: FunnelAxis = FunnelAxis(ebar0=1.0, ebar_inf=0.04, elow0=0.5, elow_inf=0.04, mu=0.1)


# --- controller -----------------------------------------------------------------------

_Pos = Annotated[float, Field(gt=0, le=1e6)]
_NonNeg = Annotated[float, Field(ge=0, le=1e6)]


class Gains(_Model):
    """Design parameters (Section 4.1 values by default)."""

    K1: tuple[_Pos, _Pos, _Pos] = Field((0.01, 0.01, 4.0), description="diag of K1, 1/s")
    K2: float = _f(50.0, None, 1e6, "additional-control gain of (25), m/s", gt=0)
    K3: tuple[_Pos, _NonNeg, _Pos, _NonNeg, _Pos] = Field(
        (50.0, 40.0, 50.0, 40.0, 30.0),
        description="K3 entries (k11, k12, k22, k23, k33) of [[k11,k12,0],[-k12,k22,-k23],[0,k23,k33]]",
    )
    gamma: float = _f(50.0, None, 1e6, "gamma of (26)", gt=0)
    gamma_chi: float = _f(0.1, None, 1e6, "gamma_chi of (30)", gt=0)
    Gamma: float = _f(200.0, None, 1e6, "Gamma of (34)", gt=0)
    sigma: float = _f(0.001, None, 1e3, "sigma-modification of (34)", gt=0)
    H: tuple[_Pos, _Pos, _Pos] = Field((200.0, 200.0, 200.0), description="H_j of (33)")
    Omega: tuple[_Pos, _Pos, _Pos] = Field((0.01, 0.01, 0.01), description="Omega_j of (33)")
    T_d: float = _f(0.05, None, 10, "DSC filter time constant of (18), s (not given: NOTES 3)", gt=0)
    delta: float = _f(1.0, None, 1e4, "approach-angle width of (5), m^2 (not given: NOTES 3)", gt=0)


class LawOptions(_Model):
    """Readings of the paper's ambiguous parts (NOTES.md)."""

    approach: Literal["toward", "literal"] = Field(
        "toward", description="(5): toward = atan2(-e_y, -e_x); literal = atan2(e_y, e_x)"
    )
    blend: Literal["wrap", "literal"] = Field(
        "wrap", description="(5): psi_d + s wrap(theta - psi_d), or theta s + psi_d (1 - s)"
    )
    wrap_error: bool = Field(True, description="wrap e_psi to (-pi, pi]")
    norm: Literal["spectral", "fro"] = Field("spectral", description="norms of (24)")


class Controller(_Model):
    law: Literal["ppc", "com"] = Field("ppc", description="ppc: eq. (32); com: eq. (51)")
    gains: Gains = Gains()
    options: LawOptions = LawOptions()


# --- the rest -------------------------------------------------------------------------


class InitialState(_Model):
    """Section 4.1 values; X_d(0) = alpha(0) (18) is computed, not given."""

    eta: tuple[float, float, float] = Field((-2.0, 2.0, 0.0), description="x, y (m), psi (rad)")
    nu: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="u, v (m/s), r (rad/s)")
    theta_hat: float = _f(0.0, 0, 1e6, "Theta_hat(0)")
    m_hat: tuple[_Pos, _Pos, _Pos] = Field((200.0, 50.0, 20.0), description="M_hat(0) diagonal")
    lambda2: float = _f(0.0, -100, 100, "lambda_2(0)")
    chi2: float = _f(0.0, -100, 100, "chi_2(0)")

    @model_validator(mode="after")
    def _finite(self) -> Self:
        for name in ("eta", "nu"):
            v = getattr(self, name)
            if not all(math.isfinite(a) and abs(a) <= 1e4 for a in v):
                raise ValueError(f"{name}: every entry must be finite and within +-1e4")
        return self


class Actuators(_Model):
    """Optional thruster limits; the paper has none (off by default)."""

    tau_u_max: float | None = Field(None, gt=0, le=1e9, description="|tau_u| limit, N")
    tau_r_max: float | None = Field(None, gt=0, le=1e9, description="|tau_r| limit, N m")


class Integrator(_Model):
    """How the closed loop is integrated (see :mod:`sim_core.integrators`)."""

    method: Literal["auto", "bdf", "rosenbrock", "dopri", "rk4"] = "auto"
    rtol: float = _f(1e-6, None, 1e-2, "relative tolerance", gt=1e-13)
    atol: float = _f(1e-8, None, 1e-2, "absolute tolerance", gt=1e-15)
    h0: float = _f(1e-6, None, 1.0, "first step (fixed step for rk4), s", gt=1e-12)
    h_min: float = _f(1e-12, None, 1e-3, "smallest step before the run is stopped, s", gt=0)
    h_max: float = _f(0.05, None, 10.0, "largest step, s", gt=0)
    stiff_start: float = _f(0.5, 0, 1e4, "auto: Rosenbrock over [0, stiff_start], s")
    stiff_span: float = _f(0.05, 0, 1e4, "auto: least time back on BDF (doubled each time BDF wins again), s")
    h_stiff: float = _f(1e-8, 0, 1.0, "auto: Dormand-Prince steps below this go to BDF, s")
    jac_every: int = Field(
        20,
        ge=1,
        le=10_000,
        description=(
            "Rosenbrock: accepted steps between Jacobians (the formula is a W-method: its order "
            "holds with a stale Jacobian; a rejected step refreshes it)"
        ),
    )


class Stopping(_Model):
    funnel_exit: bool = Field(True, description="stop when an error reaches its funnel (ppc)")
    sway_mismatch: bool = Field(True, description="stop when |X_d2 - v| >= K2")


class Scenario(_Model):
    """One run: vehicle, reference, disturbance, funnel, law, initial state, numerics."""

    name: str = Field("custom", max_length=100)
    description: str = Field("", max_length=4000)
    duration: float = _f(60.0, None, 3600.0, "simulated time, s", gt=0)
    record_rate: float = _f(
        100.0, MIN_RECORD_RATE, 1000.0, "rows per simulated second, Hz (at least one row a second)"
    )
    vehicle: Vehicle = Vehicle()
    reference: Reference = PaperReference()
    disturbance: Disturbance = Paper49Disturbance()
    funnel: Funnel = Funnel()
    controller: Controller = Controller()
    initial: InitialState = InitialState()
    actuators: Actuators = Actuators()
    integrator: Integrator = Integrator()
    stop: Stopping = Stopping()

    @model_validator(mode="after")
    def _record_budget(self) -> Self:
        rows = self.duration * self.record_rate
        if rows > 2_000_000:
            raise ValueError(f"duration x record_rate = {rows:.0f} rows; at most 2,000,000")
        return self

    @model_validator(mode="after")
    def _starts_inside_funnel(self, info: ValidationInfo) -> Self:
        # the PPC law's error map (14) is defined only inside the funnel (its run would end
        # at t = 0, or with stop.funnel_exit off run on a map of the wrong sign): refuse it
        # here instead. The comparison law (51) does not use the funnel; its runs never stop
        # at it (compiled.py), so it may start anywhere.
        if info.context and info.context.get(RECORDED):
            return self
        if self.controller.law != "ppc":
            return self
        from sim_core.initial import outside_funnel  # imports numba (never compiles)

        # the check reads only the slots it needs (start_parameters): it imports no compiler

        refusal = outside_funnel(self)
        if refusal is not None:
            # raised with the location of the start, so that an API names initial.eta
            # (pydantic prefixes the location of a ValidationError raised in a validator)
            error = PydanticCustomError("start_outside_funnel", "{refusal}", {"refusal": refusal})
            detail = InitErrorDetails(type=error, loc=("initial", "eta"), input=list(self.initial.eta))
            raise ValidationError.from_exception_data("Scenario", [detail])
        return self

    def start_parameters(self) -> tuple[FloatArray, list[FloatArray]]:
        """The slots of the compiled parameter vector ``p`` (:mod:`sim_core.layout`) that
        the tracking error at t = 0 reads, zero elsewhere, and the tables they point into:
        the reference (its kind, its fields, its waypoint table), the heading rule, the law's
        options and delta of (5), the funnel (7)-(8).

        The start check (:mod:`sim_core.initial`) needs no more, so validating a Scenario
        compiles nothing else (no disturbance table is drawn);
        :func:`sim_core.compiled.compile_scenario` writes the rest.
        """
        p = np.zeros(L.N_PARAM)
        tables: list[FloatArray] = []
        p[L.P_TAB_REF] = -1.0
        r = self.reference
        p[L.P_REF_KIND] = REF_KINDS[r.kind]
        if isinstance(r, PaperReference):
            p[L.P_PAPER_SPEED], p[L.P_PAPER_AMPLITUDE] = r.speed, r.amplitude
            p[L.P_PAPER_RATE] = r.angular_rate
        elif isinstance(r, CircleReference):
            p[L.P_CIRCLE_CX], p[L.P_CIRCLE_CY] = r.center
            p[L.P_CIRCLE_RADIUS], p[L.P_CIRCLE_RATE] = r.radius, r.angular_rate
            p[L.P_CIRCLE_PHASE] = r.phase
        elif isinstance(r, FigureEightReference):
            p[L.P_EIGHT_CX], p[L.P_EIGHT_CY] = r.center
            p[L.P_EIGHT_AX], p[L.P_EIGHT_AY] = r.half_width_x, r.half_width_y
            p[L.P_EIGHT_RATE] = r.angular_rate
        elif isinstance(r, LineReference):
            p[L.P_LINE_X0], p[L.P_LINE_Y0] = r.start
            p[L.P_LINE_SPEED], p[L.P_LINE_COURSE] = r.speed, r.course
        else:
            from sim_core.reference import waypoint_table  # scipy: only for waypoints

            p[L.P_TAB_REF] = 0
            tables.append(waypoint_table(np.asarray(r.points), r.speed))
        p[L.P_HEADING] = L.HEADING_LOS if r.heading == "los" else L.HEADING_TANGENT
        o = self.controller.options
        p[L.P_APPROACH] = L.APPROACH_LITERAL if o.approach == "literal" else L.APPROACH_TOWARD
        p[L.P_BLEND] = L.BLEND_LITERAL if o.blend == "literal" else L.BLEND_WRAP
        p[L.P_WRAP_ERR] = 1.0 if o.wrap_error else 0.0
        p[L.P_DELTA] = self.controller.gains.delta
        for j, ax in enumerate((self.funnel.x, self.funnel.y, self.funnel.psi)):
            q = L.P_FUNNEL + L.FUNNEL_STRIDE * j
            p[q + L.FUNNEL_EBAR0], p[q + L.FUNNEL_EBAR_INF] = ax.ebar0, ax.ebar_inf
            p[q + L.FUNNEL_ELOW0], p[q + L.FUNNEL_ELOW_INF] = ax.elow0, ax.elow_inf
            p[q + L.FUNNEL_MU] = ax.mu
        return p, tables

    @classmethod
    def from_record(cls, data: Any) -> Scenario:
        """A scenario read back from a run's record: checked as a Scenario, except that a
        start outside the funnel, refused since, is taken as it ran (such runs were stored
        as diverged at t = 0)."""
        return cls.model_validate(data, context={RECORDED: True})


#: the layout's code of each reference kind (``p[P_REF_KIND]``)
REF_KINDS = {
    "paper": L.REF_PAPER,
    "circle": L.REF_CIRCLE,
    "figure-eight": L.REF_FIGURE8,
    "line": L.REF_LINE,
    "waypoints": L.REF_WAYPOINTS,
}

#: validation context key of :meth:`Scenario.from_record`
RECORDED = "recorded"


def _tags(union: Any) -> set[str]:
    """The ``kind`` tags of the members of a discriminated union (``Reference``, ...)."""
    members = get_args(get_args(union)[0])  # Annotated[Union[...], Field] -> the classes
    return {m.model_fields["kind"].default for m in members}


#: the tags of the discriminated unions, by field (for readable error paths)
UNION_TAGS = {"reference": _tags(Reference), "disturbance": _tags(Disturbance)}
