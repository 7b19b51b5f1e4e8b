"""One colour per arm, shared by the live scene, the panel and the figures.

The four colours are from the Okabe-Ito palette, chosen to stay distinguishable
under the common colour-vision deficiencies (deuteranopia, protanopia,
tritanopia); each also has a name, so the panel can say which is which.  Arm
``i`` (scenario order) gets colour ``i`` (up to four arms, see
``app.scenario.loader.MAX_ARMS``; beyond that the palette repeats).
"""

from __future__ import annotations

from typing import NamedTuple


class ArmColour(NamedTuple):
    """A palette entry: a name and 8-bit RGB components."""

    name: str
    rgb: tuple[int, int, int]

    @property
    def hex(self) -> str:
        """``#rrggbb``, for HTML and matplotlib."""
        return "#{:02x}{:02x}{:02x}".format(*self.rgb)


ARM_COLOURS: tuple[ArmColour, ...] = (
    ArmColour("blue", (0, 114, 178)),
    ArmColour("orange", (230, 159, 0)),
    ArmColour("green", (0, 158, 115)),
    ArmColour("purple", (204, 121, 167)),
)


def arm_colour(index: int) -> ArmColour:
    """The colour of arm ``index`` (scenario order)."""
    return ARM_COLOURS[index % len(ARM_COLOURS)]
