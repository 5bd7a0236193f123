"""The sampler settings every experiment's config shares, and configs built from sizes."""

from __future__ import annotations

from dataclasses import dataclass

from models.checks import check_count, check_seed

__all__ = ["SamplerSettings", "config_from_sizes"]


@dataclass(frozen=True)
class SamplerSettings:
    """Warm-up steps, draws and chains of an experiment's fits, and its master seed.

    An experiment's config that fits by MCMC derives from this class (redeclaring a
    field where its default differs), so that every config names these settings alike
    and checks them alike.

    Attributes:
        num_warmup: warm-up steps per chain.
        num_samples: draws kept per chain.
        num_chains: chains per fit.
        seed: master seed; every random result of the experiment derives from it.
    """

    num_warmup: int = 500
    num_samples: int = 1000
    num_chains: int = 2
    seed: int = 0

    def __post_init__(self):
        check_count("num_warmup", self.num_warmup, minimum=0)
        check_count("num_samples", self.num_samples)
        check_count("num_chains", self.num_chains)
        check_seed(self.seed)


def config_from_sizes(config_class: type, sizes: dict, seed: int, **fields):
    """``config_class`` with the command's ``sizes`` (lists as tuples), ``seed`` and ``fields``."""
    given = {key: tuple(v) if isinstance(v, list) else v for key, v in sizes.items()}
    return config_class(**given, **fields, seed=seed)
