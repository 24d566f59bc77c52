"""What a world's target can be besides a bottle: empty drink cans and paper cups at their real sizes, and medicine
cartons standing on end, drawn per trial from a random stream of their own so that the rest of the world is the
bottle's."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field, field_validator

from robot_adapters.sim.spec_base import _choice, _range, _Spec, _uniform
from robot_adapters.sim.world_spec import Placed, Rgb

if TYPE_CHECKING:
    from robot_adapters.sim.scenario import CartonSpec

TARGET_STREAM = 3  # a target of another kind than a bottle draws from its own stream: a bottle's world stays
TARGET_KINDS = ("bottle", "can", "cup", "carton")  # what a world's target can be


def _sizes_within(what: str, sizes, heights_m: tuple[float, float], widths_m: tuple[float, float]):
    """`sizes` as (height, width) pairs within the ranges, or a ValueError naming them."""
    if not sizes or any(not (heights_m[0] <= h <= heights_m[1] and widths_m[0] <= w <= widths_m[1]) for h, w in sizes):
        raise ValueError(
            f"{what} sizes must be (height {heights_m[0]}-{heights_m[1]} m, width {widths_m[0]}-{widths_m[1]} m) "
            f"pairs, got {list(sizes)}"
        )
    return sizes


class CanSpec(_Spec):
    """Empty aluminium drink cans. Sizes (height, diameter) are the common standard ones (Wikipedia, "Beverage
    can", sizes: 250 ml slim 134 x 53 mm, 330 ml 115 x 66 mm, 330 ml sleek 146 x 58 mm, 355 ml 122 x 66 mm); an
    empty 330-355 ml aluminium can weighs about 13-15 g (same source), a slim one less."""

    sizes_m: tuple[tuple[float, float], ...] = ((0.134, 0.053), (0.115, 0.066), (0.146, 0.058), (0.122, 0.066))
    mass_kg: tuple[float, float] = _range(0.010, 0.016)
    print_colours: tuple[Rgb, ...] = ((0.8, 0.05, 0.1), (0.1, 0.25, 0.6), (0.15, 0.55, 0.25), (0.95, 0.75, 0.1))
    friction: float = Field(0.5, gt=0, le=2.0)  # painted aluminium on the hand's rubber and the table (≈0.5)

    @field_validator("sizes_m")
    @classmethod
    def _sizes(cls, v):
        return _sizes_within("can", v, (0.08, 0.18), (0.05, 0.075))


class PaperCupSpec(_Spec):
    """Empty single-wall paper hot cups. Sizes (height, rim diameter) of 4, 8 and 12 oz cups as foodservice
    catalogues list them (about 60 x 62, 93 x 80 and 110 x 90 mm); such a cup weighs 5-12 g."""

    sizes_m: tuple[tuple[float, float], ...] = ((0.060, 0.062), (0.093, 0.080), (0.110, 0.090))
    mass_kg: tuple[float, float] = _range(0.005, 0.012)
    colours: tuple[Rgb, ...] = ((0.96, 0.96, 0.94), (0.72, 0.56, 0.38), (0.85, 0.2, 0.15), (0.2, 0.35, 0.6))
    friction: float = Field(0.6, gt=0, le=2.0)  # coated paper on rubber and wood (≈0.5-0.7)

    @field_validator("sizes_m")
    @classmethod
    def _sizes(cls, v):
        return _sizes_within("cup", v, (0.05, 0.15), (0.05, 0.10))


class TargetSpec(_Spec):
    """What each trial's world has the robot fetch: one of `kinds`, drawn per trial (a bottle by default)."""

    kinds: tuple[str, ...] = ("bottle",)

    @field_validator("kinds")
    @classmethod
    def _known(cls, v):
        unknown = [k for k in v if k not in TARGET_KINDS]
        if unknown or not v:
            raise ValueError(f"target kinds must be a non-empty subset of {list(TARGET_KINDS)}, got {list(v)}")
        return v


def carton_look(rng: np.random.Generator, cartons: CartonSpec) -> dict:
    """A carton's size, colours and font, drawn from the scenario's carton ranges."""
    return dict(
        depth_m=_uniform(rng, cartons.thickness_m),
        width_m=_uniform(rng, cartons.width_m),
        height_m=_uniform(rng, cartons.height_m),
        colour=_choice(rng, cartons.board_colours),
        label_colour=_choice(rng, cartons.band_colours),
        ink_colour=_choice(rng, cartons.ink_colours),
        font=_choice(rng, cartons.fonts),
    )


def facing_yaw(rng: np.random.Generator, cartons: CartonSpec, table_yaw_rad: float) -> float:
    """A carton's yaw: a broad face within the spread of facing the room (either face: both are printed alike)."""
    yaw = table_yaw_rad + math.radians(_uniform(rng, cartons.yaw_spread_deg)) + math.pi * int(rng.integers(2))
    return math.atan2(math.sin(yaw), math.cos(yaw))


def standing_carton(look: dict) -> dict:
    """A carton's look stood on its end: its long side up, its short side across the face (which a hand's opening
    spans, where the long side would not), the name printed up the long side."""
    return {**look, "width_m": look["height_m"], "height_m": look["width_m"], "standing": True}


def target_of_kind(
    target: TargetSpec,
    can: CanSpec,
    cup: PaperCupSpec,
    cartons: CartonSpec,
    seed_trial: tuple[int, int],
    bottle: Placed,
    table_yaw_rad: float,
) -> Placed:
    """The trial's target: the bottle drawn, or where it stands an object of another kind, drawn from the target's
    own stream (the world's other draws do not move)."""
    kinds = target.kinds
    if kinds == ("bottle",):
        return bottle
    rng = np.random.default_rng([*seed_trial, TARGET_STREAM])
    kind = _choice(rng, kinds)
    if kind == "bottle":
        return bottle
    if kind == "carton":
        return dataclasses.replace(
            bottle,
            kind="carton",
            shape="",
            yaw_rad=facing_yaw(rng, cartons, table_yaw_rad),
            mass_kg=_uniform(rng, cartons.mass_kg),
            label_text=_choice(rng, cartons.names),
            texture_seed=int(rng.integers(1 << 30)),
            friction=cartons.friction,
            **standing_carton(carton_look(rng, cartons)),
        )
    if kind == "can":
        c = can
        height, diameter = _choice(rng, c.sizes_m)
        return dataclasses.replace(
            bottle,
            kind="can",
            shape="",
            height_m=height,
            width_m=diameter,
            mass_kg=_uniform(rng, c.mass_kg),
            colour=(0.77, 0.78, 0.8),
            label_colour=_choice(rng, c.print_colours),
            cap_colour=(0.77, 0.78, 0.8),
            friction=c.friction,
        )
    height, diameter = _choice(rng, cup.sizes_m)
    colour = _choice(rng, cup.colours)
    return dataclasses.replace(
        bottle,
        kind="cup",
        shape="",
        height_m=height,
        width_m=diameter,
        mass_kg=_uniform(rng, cup.mass_kg),
        colour=colour,
        label_colour=colour,
        cap_colour=colour,
        friction=cup.friction,
    )
