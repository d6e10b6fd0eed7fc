"""The number types of every file and request schema: finite (no NaN or infinity) and
strict (a JSON `true` or `"1"` is not a number), so nonsense is refused where it enters,
with the field named, instead of failing later inside the estimator."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

#: Any finite float (an integer is accepted as one).
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: A finite float above zero.
FinitePositive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
#: An integer (not a boolean, a float or a string).
Integer = Annotated[int, Field(strict=True)]
