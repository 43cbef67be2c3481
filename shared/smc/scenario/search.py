"""The search sections of a scenario file (sec. II.C, IV): the camera and its ATR, the
targets, fusion and the adapted prior."""

from __future__ import annotations

import math
from typing import ClassVar

from smc.scenario.sections import Pair, _finite, _polygon, _Spec


class DetectZoneSpec(_Spec):
    """Terrain where the ATR detects with another probability (e.g. lower under foliage)."""

    polygon: list[Pair]
    p_detect: float
    name: str = ""

    def __post_init__(self) -> None:
        _polygon("polygon", self.polygon)
        if not 0 <= self.p_detect <= 1:
            raise ValueError(f"p_detect: expected a probability, got {self.p_detect}")


class SensorSpec(_Spec):
    """The downward camera and its ATR abstraction (sec. IV, sensor parameters)."""

    radius: float = 25.0  # R, circular field of view [length]
    look_rate: float = 1.0  # Hz
    p_detect: float = 0.7  # p_d of a target inside the footprint
    p_detect_zones: list[DetectZoneSpec] = []
    position_noise: float = 25.0  # standard deviation of the measured position: Q_s = s^2 I
    p_class_correct: float = 0.8  # the observed class is right with this probability
    false_alarm_rate: float = 0.0  # mean false alarms per look (Poisson, uniform in view)
    # The camera's true footprint as a fraction of `radius`, unknown to fusion and the
    # planners, which assume `radius` (evaluation: terrain and sensor uncertainty).
    actual_radius_fraction: float = 1.0
    # Each look goes out again with the next `repeats` looks (fusion keeps one copy): a
    # lost message loses a look only if every copy is lost (0.3^3 = 2.7 % at 30 % loss).
    repeats: int = 2
    lengths: ClassVar[dict[str, int]] = {"radius": 1, "position_noise": 1}

    def __post_init__(self) -> None:
        if not 0 <= self.repeats <= 10:
            raise ValueError(f"repeats: expected 0..10, got {self.repeats}")
        if not 0 < self.actual_radius_fraction <= 10:
            raise ValueError("actual_radius_fraction: expected a positive fraction, got "
                             f"{self.actual_radius_fraction}")
        for name in ("radius", "look_rate", "position_noise"):
            val = getattr(self, name)
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name}: expected a positive number, got {val}")
        for name in ("p_detect", "p_class_correct"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: expected a probability, got {getattr(self, name)}")
        if not (0 <= self.false_alarm_rate < 100):
            raise ValueError(f"false_alarm_rate: expected a rate in [0, 100), "
                             f"got {self.false_alarm_rate}")


class TargetSpec(_Spec):
    x: float
    y: float
    adversarial: bool = False

    def __post_init__(self) -> None:
        _finite(self, "x", "y")


class TargetsSpec(_Spec):
    """Ground truth, known only to the simulated sensors (and to the evaluation)."""

    count: int = 0  # drawn uniformly in the region from the seed, unless `positions`
    adversarial: int = 0  # how many of the drawn targets are adversarial
    positions: list[TargetSpec] = []

    def __post_init__(self) -> None:
        if not 0 <= self.count <= 1000:
            raise ValueError(f"count: expected 0..1000 targets, got {self.count}")
        if not 0 <= self.adversarial <= self.count:
            raise ValueError(f"adversarial: expected 0..count ({self.count}), "
                             f"got {self.adversarial}")
        if self.positions and self.count and self.count != len(self.positions):
            raise ValueError("count: expected either `count` or `positions`, or both to agree")


class FusionSpec(_Spec):
    """Detection by SPRT, association gate, the thresholds of eq. 30 (sec. II.C, IV)."""

    p_missed_detection: float = 1e-5  # P_dreq, overall: split over max_tracks
    p_false_alarm: float = 1e-3  # alpha of each track's test
    max_tracks: int = 50  # tests the P_dreq split assumes (more are made, with a warning)
    gate: float = 9.21  # Mahalanobis^2 gate (chi-square, 2 dof, 99%)
    trace_threshold: float = 128.0  # tr(P) [length^2] below which the location is resolved
    class_entropy_threshold: float = 0.2  # nats: p_adversarial beyond 0.95 or below 0.05
    lengths: ClassVar[dict[str, int]] = {"trace_threshold": 2}

    def __post_init__(self) -> None:
        if not 0 < self.p_missed_detection < 0.5 or not 0 < self.p_false_alarm < 0.5:
            raise ValueError("p_missed_detection, p_false_alarm: expected probabilities in "
                             "(0, 0.5)")
        if not 1 <= self.max_tracks <= 10000:
            raise ValueError(f"max_tracks: expected 1..10000, got {self.max_tracks}")
        if not self.gate > 0 or not self.trace_threshold >= 0:
            raise ValueError("gate, trace_threshold: expected positive numbers")


class SearchSpec(_Spec):
    """The adapted prior of eq. 28: w_0 weighs the initial prior against the targets."""

    w0: float = 1.0
    adapt: bool = True  # false: the prior never changes (coverage only)

    def __post_init__(self) -> None:
        if not (self.w0 >= 0 and math.isfinite(self.w0)):
            raise ValueError(f"w0: expected a non-negative weight, got {self.w0}")
