"""Test cards."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path

from ...schemas import CARD_ID_PATTERN, CardCreate, CardPublic, ErrorBody
from ..deps import Engineer, ServicesDep, Viewer

router = APIRouter(prefix="/cards", tags=["cards"], responses={404: {"model": ErrorBody}})

CardId = Annotated[str, Path(pattern=CARD_ID_PATTERN)]


@router.get("", response_model=list[CardPublic], summary="All test cards")
async def list_cards(services: ServicesDep, _: Viewer) -> Any:
    return [services.cards.public(c) for c in services.cards.list()]


@router.post("", response_model=CardPublic, status_code=201, summary="Create a test card",
             responses={409: {"model": ErrorBody}, 422: {"model": ErrorBody}})
def create_card(body: CardCreate, services: ServicesDep, operator: Engineer) -> Any:
    card = services.cards.create(operator, body.id, body.name, body.entries)
    services.audit.record(operator, "card.create", target=f"card:{card.id}", entries=card.entries)
    return services.cards.public(card)


@router.get("/{card_id}", response_model=CardPublic, summary="One test card with the state of each entry")
async def get_card(card_id: CardId, services: ServicesDep, _: Viewer) -> Any:
    return services.cards.public(services.cards.get(card_id))
