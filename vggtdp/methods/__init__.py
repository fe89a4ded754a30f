"""Methods by name, each one folder of this package, found by convention (as LeRobot's policy factory):

    vggtdp/methods/<name>/configuration.py   its params section `methods.<name>` (a dataclass, every field
                                             documented, validated once), registered with `register`: what
                                             it reads and which views it sees in closed loop
    vggtdp/methods/<name>/modeling.py        its observation encoder, built from that config object

Imports run one way: modeling imports configuration, never the reverse, and this module imports neither
until a method is asked for by name (`get`), so loading params imports no method's model, and a new
folder here changes nothing that does not name it. A stage for one method depends on that method's
folder only (dvc.yaml: `vggtdp/methods/${item.method}`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

from vggtdp.checks import ConfigError

FOLDER = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Method:
    name: str
    config: type  # the dataclass of methods.<name>
    # what the dataset and the closed loop provide it: "tokens" (the token store; the closed loop runs the
    # frozen encoder), "point_cloud" (fused depth), "rgb" (the views), "proprio", "gripper", "state"
    obs_keys: tuple[str, ...]
    cameras: Callable[[Any], list[str]]  # (Params) -> the views rendered for it in closed loop
    label: str  # its name in tables and figures
    # (its config) -> keys it also reads when an option asks for them (e.g. VGGT-DP's keypoints read "rgb"), and
    # training-only labels the dataset computes (e.g. "goal_pixels"), never given in closed loop
    extra_obs_keys: Callable[[Any], tuple[str, ...]] = lambda config: ()
    label_keys: Callable[[Any], tuple[str, ...]] = lambda config: ()
    # (its config) -> whether training also fits on the task's goal frames (the goal_frames stage)
    reads_goal_frames: Callable[[Any], bool] = lambda config: False

    def keys(self, config: Any, *, training: bool = False) -> tuple[str, ...]:
        """What the dataset (training: with its labels) or the closed loop gives it under `config`
        (its methods.<name> section)."""
        extra = tuple(self.extra_obs_keys(config)) + (tuple(self.label_keys(config)) if training else ())
        return self.obs_keys + tuple(k for k in extra if k not in self.obs_keys)

    @property
    def package(self) -> str:
        """The package its configuration module is in (vggtdp.methods.<name>, or a test's own folder)."""
        return self.config.__module__.rpartition(".")[0]

    @property
    def reads_tokens(self) -> bool:
        """Its stages depend on the token store and the encoder (pipeline.token_methods)."""
        return "tokens" in self.obs_keys

    @property
    def reads_point_cloud(self) -> bool:
        """The closed loop fuses the depth of its cameras into a point cloud."""
        return "point_cloud" in self.obs_keys

    def stage(self, family: str, task: str) -> str:
        """Its DVC stage (and MLflow run) name: `train@dp-reach-v3`, `train_on_tokens@vggt_dp-reach-v3`."""
        return f"{family}{'_on_tokens' if self.reads_tokens else ''}@{self.name}-{task}"

    def modeling(self) -> ModuleType:
        """Its modeling module (imported on first use: torch and the encoder's code)."""
        return importlib.import_module(f"{self.package}.modeling")

    def _named_classes(self, policy: bool) -> list[type]:
        return [c for c in vars(self.modeling()).values() if isinstance(c, type) and getattr(c, "name", None) == self.name
                and hasattr(c, "from_config") and bool(getattr(c, "is_policy", False)) == policy]

    def policy_class(self) -> type | None:
        """The policy class of its modeling module (`is_policy`, `name` the method's) when the method is not an
        encoder under the diffusion policy (VINN's lookup); None for the diffusion methods."""
        found = self._named_classes(policy=True)
        return found[0] if found else None

    def encoder_class(self) -> type:
        """The ObservationEncoder subclass of its modeling module whose `name` is the method's."""
        module = self.modeling()
        found = self._named_classes(policy=False)
        if len(found) != 1:
            raise TypeError(f"{module.__name__} must define one observation encoder with name = {self.name!r} "
                            f"(found {len(found)})")
        return found[0]


_REGISTERED: dict[str, Method] = {}


def register(name: str, *, obs_keys: tuple[str, ...], cameras: Callable[[Any], list[str]], label: str | None = None,
             extra_obs_keys: Callable[[Any], tuple[str, ...]] | None = None,
             label_keys: Callable[[Any], tuple[str, ...]] | None = None,
             reads_goal_frames: Callable[[Any], bool] | None = None):
    """Class decorator on a method's config dataclass (in its configuration.py): declares the method `name`
    (`label`: its name in tables, default `name`; `extra_obs_keys`, `label_keys`, `reads_goal_frames`: see Method)."""
    def declare(config: type) -> type:
        if name in _REGISTERED and _REGISTERED[name].config.__qualname__ != config.__qualname__:
            raise ValueError(f"method {name!r} is declared twice ({_REGISTERED[name].config} and {config})")
        options = {k: v for k, v in (("extra_obs_keys", extra_obs_keys), ("label_keys", label_keys),
                                     ("reads_goal_frames", reads_goal_frames)) if v}
        _REGISTERED[name] = Method(name, config, tuple(obs_keys), cameras, label or name, **options)
        return config
    return declare


def available() -> list[str]:
    """Every method folder here (one with a configuration.py), whether or not params name it."""
    return sorted(p.parent.name for p in FOLDER.glob("*/configuration.py")) + sorted(
        n for n in _REGISTERED if not (FOLDER / n / "configuration.py").is_file())


def get(name: str) -> Method:
    """The method `name`: its configuration module, imported on first use. A ConfigError naming the
    choices when there is no such folder."""
    if name not in _REGISTERED:
        if not (FOLDER / name / "configuration.py").is_file():
            raise ConfigError(f"methods.{name}", name, f"unknown method; choose from {available()} "
                                                       f"(a method is a folder vggtdp/methods/<name>/)")
        importlib.import_module(f"{__name__}.{name}.configuration")
        if name not in _REGISTERED:
            raise TypeError(f"vggtdp/methods/{name}/configuration.py must register its config with "
                            f"@register({name!r}, ...)")
    return _REGISTERED[name]


def unregister(name: str) -> None:
    """Forget a method declared outside this folder (a test's toy method)."""
    _REGISTERED.pop(name, None)
