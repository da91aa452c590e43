"""mbeann_jax: batched MBEANN-family neuroevolution in JAX.

Host side (genomes, mutation, selection) is numpy; device side (compiled populations, network
step, rollouts) is pure JAX. See ``docs/architecture.md``.
"""

from mbeann_jax.genome import Genome

__all__ = ["Genome"]
__version__ = "0.1.0"
