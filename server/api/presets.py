from __future__ import annotations

from fastapi import APIRouter, HTTPException, Path

from server.model import ErrorDetail
from server.schemas import PresetSummary
from sim_core.presets import UnknownPreset, list_presets, load_preset, preset_names
from sim_core.scenario import Scenario

router = APIRouter(prefix="/api/presets", tags=["presets"])


@router.get("", response_model=list[PresetSummary], summary="The scenarios that ship")
async def presets() -> list[dict]:
    return list_presets()


@router.get(
    "/{name}",
    response_model=Scenario,
    summary="One preset as a full Scenario",
    responses={404: {"model": ErrorDetail}},
)
async def preset(name: str = Path(max_length=200)) -> Scenario:
    try:
        if name not in preset_names():  # names only: never a path
            raise UnknownPreset(name)
        return load_preset(name)
    except UnknownPreset as exc:
        raise HTTPException(404, str(exc)) from None
