"""The base of every config section and the annotated number types they share.

A low-level module (pydantic only): :mod:`exo.config.schema` builds the whole configuration from
these, and a controller that owns a config section (:mod:`exo.control`) declares it with
them beside its class, without importing the schema.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]
PosVec3 = tuple[PosFloat, PosFloat, PosFloat]
NonNegVec3 = tuple[NonNegFloat, NonNegFloat, NonNegFloat]
Range = tuple[float, float]


class Strict(BaseModel):
    """A config section: unknown keys rejected, frozen, no inf/nan anywhere (a bound of
    inf or a gain of nan is never what a user meant)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
