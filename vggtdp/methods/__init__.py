"""Methods by name, each declared once, in one module of this package: its config dataclass (the params
section `methods.<name>`, checked when params are loaded), the observations it reads, the views it sees
in closed loop and how its observation encoder is built. Every module here is a method, found by
convention, so adding one is a new file here plus its entry under `methods:` in params.yaml (and
`pipeline:`); nothing else lists methods. Importing this package does not import torch: a method's
`build_encoder` imports its encoder when it is called.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Method:
    name: str
    config: type  # the dataclass of methods.<name>
    obs_keys: tuple[str, ...]  # what the dataset provides it ("tokens" come from the token store)
    build_encoder: Callable[[Any, int, Any], Any]  # (its config, n_obs_steps, WindowDataset) -> ObservationEncoder
    encoder_class: Callable[[], type]  # the ObservationEncoder class, to rebuild a saved policy
    cameras: Callable[[Any], list[str]]  # (Params) -> the views rendered for it in closed loop

    @property
    def reads_tokens(self) -> bool:
        """Its stages depend on the token store and the encoder (pipeline.token_methods)."""
        return "tokens" in self.obs_keys

    def stage(self, family: str, task: str) -> str:
        """Its DVC stage (and MLflow run) name: `train@dp-reach-v3`, `train_on_tokens@vggt_dp-reach-v3`."""
        return f"{family}{'_on_tokens' if self.reads_tokens else ''}@{self.name}-{task}"


METHODS: dict[str, Method] = {}


def register(name: str, *, obs_keys, build_encoder, encoder_class, cameras):
    """Class decorator on a method's config dataclass: declares the method `name`."""
    def declare(config: type) -> type:
        if name in METHODS:
            raise ValueError(f"method {name!r} is declared twice ({METHODS[name].config} and {config})")
        METHODS[name] = Method(name, config, tuple(obs_keys), build_encoder, encoder_class, cameras)
        return config
    return declare


for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")
