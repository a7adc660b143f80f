"""The named slots of layout.py tile their arrays: every index has one name, none two."""

from __future__ import annotations

from collections import Counter

from sim_core import layout as L


def _tiles(slots: list[int], n: int) -> None:
    counts = Counter(slots)
    assert sorted(counts) == list(range(n)), sorted(set(range(n)) ^ set(counts))
    assert all(c == 1 for c in counts.values()), {k: c for k, c in counts.items() if c > 1}


def _block(start: int, n: int) -> list[int]:
    return list(range(start, start + n))


def test_state_slots_tile_the_state_vector():
    slots = [
        L.X,
        L.Y,
        L.PSI,
        L.U,
        L.V,
        L.R,
        *_block(L.XD0, 3),
        L.LAMBDA2,
        L.CHI2,
        *_block(L.MHAT0, 3),
        L.THETA_HAT,
    ]
    _tiles(slots, L.N_STATE)
    assert list(range(L.N_STATE))[L.ETA] == [L.X, L.Y, L.PSI]
    assert list(range(L.N_STATE))[L.NU] == [L.U, L.V, L.R]
    assert list(range(L.N_STATE))[L.XD] == _block(L.XD0, 3)
    assert list(range(L.N_STATE))[L.MHAT] == _block(L.MHAT0, 3)


def test_aux_slots_tile_the_aux_vector():
    slots = [
        L.A_XD,
        L.A_YD,
        L.A_PSID,
        L.A_PSI_ALPHA,
        *_block(L.A_E, 3),
        *_block(L.A_EBAR, 3),
        *_block(L.A_ELOW, 3),
        L.A_TAU_U,
        L.A_TAU_R,
        L.A_N2,
        L.A_XD2_MISMATCH,
        *_block(L.A_D, 3),
    ]
    _tiles(slots, L.N_AUX)


# the slots each reference and disturbance kind uses; kinds share their block
REF_SLOTS = {
    "paper": [L.P_PAPER_SPEED, L.P_PAPER_AMPLITUDE, L.P_PAPER_RATE],
    "circle": [L.P_CIRCLE_CX, L.P_CIRCLE_CY, L.P_CIRCLE_RADIUS, L.P_CIRCLE_RATE, L.P_CIRCLE_PHASE],
    "figure-eight": [L.P_EIGHT_CX, L.P_EIGHT_CY, L.P_EIGHT_AX, L.P_EIGHT_AY, L.P_EIGHT_RATE],
    "line": [L.P_LINE_X0, L.P_LINE_Y0, L.P_LINE_SPEED, L.P_LINE_COURSE],
}
DIST_SLOTS = {
    "paper": [L.P_DIST_SCALE],
    "current": [L.P_CURRENT_SPEED, L.P_CURRENT_DIRECTION],
}


def test_parameter_slots_tile_the_parameter_vector():
    funnel_fields = [L.FUNNEL_EBAR0, L.FUNNEL_EBAR_INF, L.FUNNEL_ELOW0, L.FUNNEL_ELOW_INF, L.FUNNEL_MU]
    assert sorted(funnel_fields) == list(range(L.FUNNEL_STRIDE))
    slots = [
        L.P_M11,
        L.P_M22,
        L.P_M33,
        L.P_XU,
        L.P_XUU,
        L.P_YV,
        L.P_YVV,
        L.P_NR,
        L.P_NRR,
        *_block(L.P_K1, 3),
        L.P_K2,
        L.P_K3_11,
        L.P_K3_12,
        L.P_K3_22,
        L.P_K3_23,
        L.P_K3_33,
        L.P_GAMMA,
        L.P_GAMMA_CHI,
        L.P_GAMMA_THETA,
        L.P_SIGMA,
        *_block(L.P_H, 3),
        *_block(L.P_OMEGA, 3),
        L.P_TD,
        L.P_DELTA,
        *[L.P_FUNNEL + L.FUNNEL_STRIDE * j + f for j in range(3) for f in funnel_fields],
        L.P_LAW,
        L.P_HEADING,
        L.P_APPROACH,
        L.P_BLEND,
        L.P_NORM,
        L.P_WRAP_ERR,
        L.P_REF_KIND,
        *_block(L.P_REF, L.N_REF),
        L.P_DIST_KIND,
        *_block(L.P_DIST, L.N_DIST),
        L.P_TAU_U_MAX,
        L.P_TAU_R_MAX,
        L.P_TAB_REF,
        L.P_TAB_DIST,
        L.P_STOP_FUNNEL,
        L.P_STOP_SWAY,
    ]
    _tiles(slots, L.N_PARAM)


def test_each_kind_has_distinct_slots_inside_its_block():
    for table, start, n in ((REF_SLOTS, L.P_REF, L.N_REF), (DIST_SLOTS, L.P_DIST, L.N_DIST)):
        for kind, slots in table.items():
            assert len(set(slots)) == len(slots), kind
            assert all(start <= q < start + n for q in slots), kind
