"""View-aware prompts: which side of the object a camera looks at, and the prompt text it gets.

Giving every view the same prompt asks the back view for the "pink nose" too, and the cross-view attention then
spreads the face further (Janus / multi-face artefacts). Each camera is given a direction from its orbit angles
(azimuth 0 = front, +Z; elevation 90 = top, see :mod:`.cameras`), and the base prompt is joined with that
direction's phrase.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import GTexError
from ..render.cameras import Camera, CameraSet

#: The directions, in the order the node lists their phrases.
DIRECTIONS = ("front", "side", "back", "top", "bottom")
#: Default phrases (what view-dependent prompting in DreamFusion-style methods appends).
DEFAULT_PHRASES = {"front": "front view", "side": "side view", "back": "back view", "top": "overhead view",
                   "bottom": "bottom view"}


class ViewPromptError(GTexError):
    """Bad view-prompt settings."""


@dataclass(frozen=True)
class DirectionRule:
    """How orbit angles map to a direction.

    Attributes:
        top_elevation: cameras at or above this elevation (degrees) look at the top, at or below its negative at
            the bottom (75: the paper's 60-degree ring still sees the front, sides and back).
        front_half_angle: azimuths within this many degrees of 0 are the front, within it of 180 the back; the
            rest are sides.
    """

    top_elevation: float = 75.0
    front_half_angle: float = 45.0

    def __post_init__(self):
        if not 0.0 < self.top_elevation <= 90.0:
            raise ViewPromptError(f"top_elevation must lie in (0, 90] degrees, got {self.top_elevation}")
        if not 0.0 <= self.front_half_angle <= 90.0:
            raise ViewPromptError(f"front_half_angle must lie in [0, 90] degrees, got {self.front_half_angle}")

    def direction(self, camera: Camera) -> str:
        """'front' | 'side' | 'back' | 'top' | 'bottom' for ``camera``."""
        if camera.elevation >= self.top_elevation:
            return "top"
        if camera.elevation <= -self.top_elevation:
            return "bottom"
        off_front = abs((camera.azimuth + 180.0) % 360.0 - 180.0)  # 0..180 degrees from the front
        if off_front <= self.front_half_angle:
            return "front"
        if off_front >= 180.0 - self.front_half_angle:
            return "back"
        return "side"


def join_prompt(base: str, phrase: str) -> str:
    """``base, phrase`` (either may be empty; whitespace and stray commas at the joint trimmed)."""
    parts = [p.strip().strip(",").strip() for p in (base, phrase)]
    return ", ".join(p for p in parts if p)


@dataclass(frozen=True)
class ViewPrompts:
    """The prompt text for each direction.

    Attributes:
        base: the prompt every view shares.
        phrases: direction -> the phrase appended for it (every name in :data:`DIRECTIONS`).
        rule: the angle thresholds.
    """

    base: str
    phrases: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_PHRASES))
    rule: DirectionRule = DirectionRule()

    def __post_init__(self):
        unknown = sorted(set(self.phrases) - set(DIRECTIONS))
        missing = [d for d in DIRECTIONS if d not in self.phrases]
        if unknown or missing:
            raise ViewPromptError(f"phrases must name exactly the directions {list(DIRECTIONS)}; "
                                  f"unknown {unknown}, missing {missing}")

    def text(self, direction: str) -> str:
        if direction not in self.phrases:
            raise ViewPromptError(f"unknown direction {direction!r}; expected one of {list(DIRECTIONS)}")
        return join_prompt(self.base, self.phrases[direction])

    def directions(self, cameras: CameraSet | list[Camera]) -> list[str]:
        """The direction of each camera, in camera order."""
        return [self.rule.direction(c) for c in cameras]

    def texts(self, cameras: CameraSet | list[Camera]) -> list[str]:
        """The prompt of each camera, in camera order."""
        return [self.text(d) for d in self.directions(cameras)]
