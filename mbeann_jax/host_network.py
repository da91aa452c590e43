"""Numpy version of the two-phase MBEANN network step, for B networks at once.

The device path runs ``mbeann_jax.phenotype.network_step`` under ``vmap``; this module runs the
same update with numpy on the host. It is used where the physics runs outside JAX: the native
MuJoCo evaluator (``backend="mujoco"``) and the Gymnasium replay of champions
(``mbeann-jax evaluate``).

Inputs are the compiled arrays of ``mbeann_jax.phenotype.compile_population`` (a ``Population``
or any object with the same fields): ``weights (B, N, N)`` with ``weights[b, dst, src]``,
``bias (B, N)``, ``hidden_mask (B, N)``, ``n_inputs`` (I) and ``n_outputs`` (O). Slot layout:
``0..I-1`` inputs, ``I..I+O-1`` outputs, ``I+O..`` hidden nodes, then padding (zero weights in
and out, so its value never matters; it is kept at 0 here).

One step, with ``v`` the node values (zero at the start of an episode):

1. ``v[:I] = x`` (the already normalized observation);
2. every hidden node at once: ``v_h = sigmoid(g * (W[h, :] @ v - b_h))``, reading the current
   inputs and the previous hidden and output values;
3. every output at once: ``v_o = sigmoid(g * (W[o, :] @ v - b_o))``, reading the current inputs,
   the new hidden values and the previous outputs.

The gain is ``g = GAIN = 4.629740``. Outputs are in [0, 1]; actions are ``2 * y - 1``.

Precision: the arrays are converted to ``dtype`` (float64 by default, the reference precision;
pass ``np.float32`` to mimic the device more closely). The device computes in float32, so the
two agree to about 1e-6 per step, not bitwise.

Example:
    >>> net = HostNetwork(compile_population(genomes))   # doctest: +SKIP
    >>> net.reset()                                       # doctest: +SKIP
    >>> y = net.step(obs_batch)                           # (B, O) in [0, 1] # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import expit

GAIN = 4.629740
"""Sigmoid gain (the paper's alpha); must equal the device's gain in ``phenotype``."""


def host_arrays(population: Any, dtype: type = np.float64) -> dict[str, Any]:
    """Extract the compiled population's arrays as numpy.

    Args:
        population: a ``phenotype.Population`` (JAX or numpy leaves) or any object with fields
            ``weights (B, N, N)``, ``bias (B, N)``, ``hidden_mask (B, N)``, ``n_inputs``,
            ``n_outputs``.
        dtype: floating dtype of the returned weights and biases.

    Returns:
        A dict with ``weights``, ``bias`` (``dtype``), ``hidden_mask`` (bool), ``n_inputs``,
        ``n_outputs`` (int).
    """
    weights = np.asarray(population.weights, dtype=dtype)
    bias = np.asarray(population.bias, dtype=dtype)
    hidden_mask = np.asarray(population.hidden_mask, dtype=bool)
    if weights.ndim != 3 or weights.shape[1] != weights.shape[2]:
        raise ValueError(f"weights must have shape (B, N, N), got {weights.shape}")
    if bias.shape != weights.shape[:2] or hidden_mask.shape != weights.shape[:2]:
        raise ValueError(
            f"bias {bias.shape} and hidden_mask {hidden_mask.shape} must have shape "
            f"{weights.shape[:2]} to match weights {weights.shape}"
        )
    n_inputs, n_outputs = int(population.n_inputs), int(population.n_outputs)
    if n_inputs + n_outputs > weights.shape[1]:
        raise ValueError(
            f"capacity {weights.shape[1]} is smaller than n_inputs + n_outputs = "
            f"{n_inputs + n_outputs}"
        )
    return {
        "weights": weights,
        "bias": bias,
        "hidden_mask": hidden_mask,
        "n_inputs": n_inputs,
        "n_outputs": n_outputs,
    }


def network_step_numpy(
    weights: np.ndarray,
    bias: np.ndarray,
    hidden_mask: np.ndarray,
    n_inputs: int,
    n_outputs: int,
    values: np.ndarray,
    x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One two-phase update of B networks (pure function).

    Args:
        weights: (B, N, N) ``weights[b, dst, src]``.
        bias: (B, N).
        hidden_mask: (B, N) bool, True at real hidden slots.
        n_inputs: I.
        n_outputs: O.
        values: (B, N) node values of the previous step (zeros at the episode start).
        x: (B, I) network inputs (normalized observations).

    Returns:
        ``(new_values (B, N), y (B, O))`` with y in [0, 1]. ``values`` is not modified.
    """
    i, o = n_inputs, n_outputs
    x = np.asarray(x, dtype=weights.dtype)
    if x.shape != (weights.shape[0], i):
        raise ValueError(f"x must have shape {(weights.shape[0], i)}, got {x.shape}")
    v = np.array(values, dtype=weights.dtype, copy=True)
    v[:, :i] = x
    # Phase 1: hidden nodes from current inputs, previous hidden and outputs.
    pre = np.einsum("bds,bs->bd", weights, v) - bias
    hidden = expit(GAIN * pre)
    v = np.where(hidden_mask, hidden, v)
    # Phase 2: outputs from current inputs, new hidden values and previous outputs.
    pre_out = np.einsum("bds,bs->bd", weights[:, i : i + o, :], v) - bias[:, i : i + o]
    y = expit(GAIN * pre_out)
    v[:, i : i + o] = y
    v = np.where(hidden_mask | (np.arange(v.shape[1]) < i + o), v, 0.0)
    return v, y


class HostNetwork:
    """B compiled networks stepped with numpy (stateful convenience wrapper).

    Args:
        population: a compiled population (see ``host_arrays``).
        dtype: computation dtype (float64 by default).

    Example:
        >>> net = HostNetwork(pop)          # doctest: +SKIP
        >>> net.reset(); y = net.step(x)    # doctest: +SKIP
    """

    def __init__(self, population: Any, dtype: type = np.float64) -> None:
        arrays = host_arrays(population, dtype)
        self.weights: np.ndarray = arrays["weights"]
        self.bias: np.ndarray = arrays["bias"]
        self.hidden_mask: np.ndarray = arrays["hidden_mask"]
        self.n_inputs: int = arrays["n_inputs"]
        self.n_outputs: int = arrays["n_outputs"]
        self.values: np.ndarray = np.zeros(self.bias.shape, dtype=dtype)

    @property
    def batch_size(self) -> int:
        """Number of networks B."""
        return int(self.weights.shape[0])

    def reset(self, which: np.ndarray | None = None) -> None:
        """Zero the node values (the start of an episode).

        Args:
            which: optional (B,) bool mask; only those networks are reset. None resets all.
        """
        if which is None:
            self.values[:] = 0.0
        else:
            self.values[np.asarray(which, dtype=bool)] = 0.0

    def step(self, x: np.ndarray) -> np.ndarray:
        """Advance every network one step.

        Args:
            x: (B, I) network inputs (already normalized).

        Returns:
            (B, O) outputs in [0, 1]; actions are ``2 * y - 1``.
        """
        self.values, y = network_step_numpy(
            self.weights,
            self.bias,
            self.hidden_mask,
            self.n_inputs,
            self.n_outputs,
            self.values,
            x,
        )
        return y

    def act(self, x: np.ndarray) -> np.ndarray:
        """Step and map the outputs to actions in [-1, 1] (``2 * y - 1``).

        Args:
            x: (B, I) network inputs.

        Returns:
            (B, O) actions.
        """
        return 2.0 * self.step(x) - 1.0


def normalize_obs(
    obs: np.ndarray, mean: np.ndarray, std: np.ndarray, clip: float | None = 5.0
) -> np.ndarray:
    """OpenAI-ES input normalization on the host: ``clip((obs - mean) / std, -clip, clip)``.

    Args:
        obs: (..., obs_dim) raw observations.
        mean: (obs_dim,) or broadcastable.
        std: (obs_dim,) or broadcastable.
        clip: clip bound; None for no clipping.

    Returns:
        The normalized observations (float64).
    """
    z = (np.asarray(obs, np.float64) - mean) / std
    if clip is not None:
        z = np.clip(z, -clip, clip)
    return z
