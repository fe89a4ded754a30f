"""The checks every params section uses: one error type that names the key, and one helper per kind of
value (ranges, devices, camera lists), so each rule is written once (vggtdp.config and the method
modules of vggtdp.methods use them)."""

from __future__ import annotations

import re
from typing import Any

CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
MISSING = object()  # ConfigError's value for a key or section that is absent


class ConfigError(ValueError):
    """A bad params value: the message names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        what = "is missing" if value is MISSING else f"= {value!r} is invalid"
        super().__init__(f"params: `{key}` {what}: {allowed}")


def check(ok: bool, key: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(key, value, allowed)


def at_least(key: str, value: int | float, minimum: int | float) -> None:
    check(value >= minimum, key, value, f"must be >= {minimum}")


def positive(key: str, value: float) -> None:
    check(value > 0, key, value, "must be > 0")


def check_device(key: str, device: str) -> None:
    """The one check of every device key (what vggtdp.runtime.resolve_device accepts)."""
    check(device in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:\d+", device) is not None, key, device,
           "must be auto, cpu, cuda or cuda:N")


def check_cameras(key: str, cameras: list[str], allowed: list[str] | tuple[str, ...] = CAMERAS,
                   among: str = "MetaWorld's cameras") -> None:
    """The one check of every list of cameras: at least one, each one of `allowed`, no duplicates."""
    check(len(cameras) > 0, key, cameras, "list at least one camera")
    for cam in cameras:
        check(cam in allowed, key, cam, f"unknown camera; choose from {among} {list(allowed)}")
    check(len(set(cameras)) == len(cameras), key, cameras, "no duplicates")
