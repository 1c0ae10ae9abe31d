"""Load an ONNX reward model and compute batched rewards with onnxruntime.

A model is a ``.onnx`` file, or a folder holding ``model.onnx`` and ``card.json``; the
ONNX graph and its ``metadata_props`` follow :mod:`gym_drex._format`. Nothing here
imports torch.

Backends: onnxruntime loads and checks every model. Where the graph is an affine map
with tanh outputs (the improved preset's linear net, which every bundled model
has), the rewards are computed by :mod:`gym_drex._affine` instead, a
folded numpy form of the same graph that skips onnxruntime's fixed cost per call (the
wrapper's overhead on a HalfCheetah step falls from about 20% to about 4%). It is
used only after it agrees with onnxruntime on a probe batch at load time; it computes
in float64, so its rewards differ from onnxruntime's float32 ones by about 1e-6
(enough for a PPO run to take another path than with onnxruntime, though not
another kind of path). ``backend=`` (or the ``GYM_DREX_REWARD_BACKEND`` environment
variable) picks one: ``"auto"`` (the default), ``"onnxruntime"`` or ``"numpy"``.

Non-finite rewards: a model whose output is NaN or infinite for an all-zero input is
refused at load time, and any NaN or infinite reward computed later raises a
``ValueError`` that names the model and the offending rows. A silent replacement
would hide a broken model from the RL run it ruins, so there is no fallback value.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import onnxruntime as ort
from gymnasium import spaces

from gym_drex._affine import AffineTanh, compile_affine
from gym_drex._format import (
    flat_dim,
    space_to_json,
    spaces_compatible,
)
from gym_drex._model_file import describe, locate

__all__ = ["RewardModel", "session_options", "BACKENDS", "BACKEND_ENV"]

_PREFIX = "gym_drex."

#: The values of ``RewardModel.load(backend=...)``.
BACKENDS = ("auto", "onnxruntime", "numpy")
#: The environment variable that sets the default backend (``"auto"`` when unset).
BACKEND_ENV = "GYM_DREX_REWARD_BACKEND"


def session_options() -> ort.SessionOptions:
    """onnxruntime options tuned for small, frequent calls from one thread.

    One intra-op and one inter-op thread, sequential execution and no spinning: a
    reward net is tiny, so a thread pool only adds wake-up latency, and spinning
    threads would steal CPU from the simulator (and from the other workers of a
    SubprocVecEnv).

    Example:
        >>> session_options().intra_op_num_threads
        1
    """
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3
    return so


class RewardModel:
    """A learned reward R(s'[, a]) backed by an onnxruntime session.

    Build one with :meth:`load`. Calling it takes a batch of flattened next
    observations (and actions, when :attr:`uses_action`) and returns one float32
    reward per row. :meth:`reward_one` is the fast path for a single transition; it
    reuses preallocated input buffers, so one model should not be called from several
    threads at once.

    Attributes:
        path: the file or folder it was loaded from.
        onnx_path: the ``.onnx`` file.
        card: the folder's ``card.json`` as a dict, or None for a bare ``.onnx``.
        metadata: the raw gym-drex ``metadata_props`` (empty when there were none).
        id: the ``DREX-*`` id, or None.
        env_id: the base env id, or None.
        env_kwargs: kwargs for the base env.
        obs_dim: size of the flattened observation.
        act_dim: size of the flattened action (0 when actions are unused).
        uses_action: whether the model takes an ``act`` input.
        obs_space: :func:`~gym_drex._format.space_to_json` of the observation space
            the model was fit on, or None when unknown.
        act_space: the same for the action space, or None.
        backend: what computes the rewards: ``"numpy"`` (the folded affine-tanh
            form, checked against onnxruntime at load) or ``"onnxruntime"``.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.testing import make_linear_model
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
        >>> model = RewardModel.load(path)
        >>> model.obs_dim, model.uses_action, model.env_id
        (3, False, 'HalfCheetah-v5')
        >>> model(np.zeros((5, 3))).shape
        (5,)
    """

    def __init__(
        self,
        session: ort.InferenceSession,
        *,
        path: Path,
        onnx_path: Path,
        metadata: dict[str, str],
        card: dict[str, Any] | None,
        obs_name: str,
        act_name: str | None,
        out_name: str,
        obs_dim: int,
        act_dim: int,
        obs_space: dict[str, Any] | None,
        act_space: dict[str, Any] | None,
        model_id: str | None,
        env_id: str | None,
        env_kwargs: dict[str, Any],
    ) -> None:
        self._session = session
        # The C++ session behind InferenceSession.run skips per-call Python-side
        # validation (about 1 us of a ~5 us call); fall back if a future onnxruntime
        # renames it.
        inner = getattr(session, "_sess", None)
        self._run = inner.run if inner is not None and hasattr(inner, "run") else None
        self.path = path
        self.onnx_path = onnx_path
        self.metadata = metadata
        self.card = card
        self.id = model_id
        self.env_id = env_id
        self.env_kwargs = env_kwargs
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.uses_action = act_name is not None
        self.obs_space = obs_space
        self.act_space = act_space
        self._obs_name, self._act_name, self._outputs = obs_name, act_name, [out_name]
        self._out_rank = max(len(session.get_outputs()[0].shape), 1)
        self._batches: dict[int, _Bound] = {}  # batch size -> bound buffers
        one = self._bind(1)
        self._bound = one.run if one is not None else None
        self._obs1 = one.obs if one is not None else np.zeros((1, obs_dim), np.float32)
        self._act1 = one.act if one is not None else np.zeros((1, max(act_dim, 1)), np.float32)
        self._out1 = one.out if one is not None else None
        self._feed1 = {obs_name: self._obs1}
        if act_name is not None:
            self._feed1[act_name] = self._act1
        self._fast: AffineTanh | None = None
        self.backend = "onnxruntime"
        self._backend_request = "auto"

    # ----------------------------------------------------------------- loading
    @classmethod
    def load(cls, path: str | os.PathLike, *, backend: str | None = None) -> RewardModel:
        """Load a ``.onnx`` file or a model folder (``model.onnx`` + ``card.json``).

        Args:
            path: the file or folder.
            backend: ``"auto"`` (the folded numpy form where the graph is an affine map
                with tanh outputs and agrees with onnxruntime, else onnxruntime),
                ``"onnxruntime"``, or ``"numpy"`` (an error where it cannot be used).
                None reads ``GYM_DREX_REWARD_BACKEND``, default ``"auto"``.

        Returns:
            The model, with a session built by :func:`session_options`.

        Example:
            >>> import tempfile, pathlib
            >>> from gym_drex.testing import write_model_folder
            >>> folder = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "cheetah")
            >>> model = RewardModel.load(folder)
            >>> model.id, model.card["metrics"]["pearson"], model.backend
            ('DREX-HalfCheetah-v0', 0.8, 'numpy')
            >>> RewardModel.load(folder, backend="onnxruntime").backend
            'onnxruntime'

        Raises:
            FileNotFoundError: if ``path`` or the folder's ``model.onnx`` is missing.
            ValueError: if the file is not ONNX, its metadata has an unknown format
                version or contradicts the graph, the graph does not look like a
                reward model, ``card.json`` is unreadable or its sha256 does not
                match, or the model returns NaN/inf for an all-zero input; for an unknown
                ``backend``, or ``"numpy"`` for a graph it cannot compute.
        """
        backend = _backend_choice(backend)
        path, onnx_path, card = locate(path)
        try:
            session = ort.InferenceSession(
                str(onnx_path), session_options(), providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own exception types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(
                f"`path` should be an ONNX model. onnxruntime cannot load "
                f"{str(onnx_path)!r}: {first}"
            ) from e
        raw = session.get_modelmeta().custom_metadata_map
        metadata = {k: v for k, v in raw.items() if k.startswith(_PREFIX)}
        kwargs = describe(session, metadata, onnx_path)
        if card is not None:  # the card is what registration used; it wins
            kwargs["model_id"] = card.get("id", kwargs["model_id"])
            kwargs["env_id"] = card.get("env_id", kwargs["env_id"])
            if isinstance(card.get("env_kwargs"), dict):
                kwargs["env_kwargs"] = card["env_kwargs"]
        model = cls(session, path=path, onnx_path=onnx_path, metadata=metadata, card=card, **kwargs)
        model._backend_request = backend
        if backend != "onnxruntime":
            model._use_affine(onnx_path.read_bytes(), required=backend == "numpy")
        model._probe()
        return model

    def _use_affine(self, data: bytes, *, required: bool) -> None:
        """Switch to the folded numpy form if the graph folds and agrees with onnxruntime
        on a probe batch (zeros and normal rows at two scales)."""
        fast = compile_affine(data, self._obs_name, self._act_name, self.obs_dim, self.act_dim,
                              self._outputs[0])  # fmt: skip
        why = "its graph is not an affine map with tanh outputs"
        if fast is not None:
            rng = np.random.default_rng(0)

            def rows(d: int) -> np.ndarray:
                x = [np.zeros((1, d)), rng.normal(0, 1, (31, d)), rng.normal(0, 10, (32, d))]
                return np.concatenate(x).astype(np.float32)

            obs = rows(self.obs_dim)  # float32: what onnxruntime is fed
            act = rows(self.act_dim) if self._act_name is not None else None
            feed = {self._obs_name: obs}
            if act is not None:
                feed[self._act_name] = act
            want = np.asarray(self._infer(feed), np.float64).reshape(-1)
            with np.errstate(all="ignore"):  # a broken model's inf/NaN: _probe names it
                same = fast.agrees(obs, act, want)
            if same:
                self._fast, self.backend = fast, "numpy"
                return
            why = "its folded form disagrees with onnxruntime on the probe batch"
        if required:
            raise ValueError(
                f"`backend` 'numpy' cannot compute {str(self.path)!r}: {why}; use 'auto' "
                f"or 'onnxruntime'"
            )

    def _probe(self) -> None:
        act = self._act1 if self.uses_action else None
        out = self(np.zeros((1, self.obs_dim), np.float32), act)
        if out.shape != (1,):  # pragma: no cover - __call__ already checks
            raise ValueError(f"`reward` output should have shape (1,). Received {out.shape}")

    # ------------------------------------------------------------------ calls
    def __call__(self, obs: Any, act: Any = None) -> np.ndarray:
        """Rewards for a batch of flattened next observations (and actions).

        Args:
            obs: array-like of shape ``(N, obs_dim)``, any real dtype.
            act: array-like of shape ``(N, act_dim)``; required when
                :attr:`uses_action`, ignored otherwise.

        Returns:
            float32 array of shape ``(N,)``.

        Example:
            >>> import tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       act_dim=1, weights=np.array([1.0, 1.0, 10.0]), tanh=False)
            >>> RewardModel.load(p)([[1, 2], [3, 4]], [[0.5], [0.0]])
            array([8., 7.], dtype=float32)

        Raises:
            ValueError: for a wrong shape, a missing ``act``, or a NaN/inf reward.
        """
        obs = _real_array(obs, "obs")
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            hint = " (use reward_one for a single observation)" if obs.ndim == 1 else ""
            raise ValueError(
                f"`obs` should have shape (N, {self.obs_dim}). Received {obs.shape}{hint}"
            )
        n = obs.shape[0]
        if self._act_name is not None:
            if act is None:
                raise ValueError(
                    f"`act` should be given: reward model {str(self.path)!r} uses actions "
                    f"(act_dim {self.act_dim}). Received None"
                )
            act = _real_array(act, "act")
            if act.ndim != 2 or act.shape != (n, self.act_dim):
                raise ValueError(
                    f"`act` should have shape ({n}, {self.act_dim}) to match `obs`. "
                    f"Received {act.shape}"
                )
        else:
            act = None
        if self._fast is not None:
            out = self._fast.batch(_as_float(obs), None if act is None else _as_float(act))
            if not np.isfinite(out).all():
                self._raise_nonfinite(np.flatnonzero(~np.isfinite(out)), out)
            return out
        bound = self._batches.get(n)
        if bound is None and 1 < n and len(self._batches) < _MAX_BOUND_BATCHES:
            bound = self._bind(n)  # a vector env calls with the same n every step
        if bound is not None and n > 1:
            np.copyto(bound.obs, obs, casting="unsafe")
            if self._act_name is not None:
                np.copyto(bound.act, act, casting="unsafe")
            bound.run()
            out = bound.out.reshape(-1).copy()  # the buffer is reused by the next call
        else:
            feed = {self._obs_name: np.ascontiguousarray(obs, dtype=np.float32)}
            if self._act_name is not None:
                feed[self._act_name] = np.ascontiguousarray(act, dtype=np.float32)
            out = self._infer(feed).reshape(-1)
        if out.shape[0] != obs.shape[0]:
            raise ValueError(
                f"Reward model {str(self.path)!r} should return one reward per row: "
                f"{obs.shape[0]} rows in, {out.shape[0]} values out"
            )
        if not np.isfinite(out).all():
            self._raise_nonfinite(np.flatnonzero(~np.isfinite(out)), out)
        return out.astype(np.float32, copy=False)

    def _rewards64(self, obs: np.ndarray, act: np.ndarray | None) -> np.ndarray:
        """A batch's rewards as a new float64 array: the vector wrapper's path.

        On the numpy backend with tanh-bounded terms (the bundled linear nets), and for
        float arrays of the right shape, the rewards are computed as :meth:`reward_one`
        computes them, in float64 without the float32 rounding of :meth:`__call__`, and
        one dot product tests them all for NaN. That is four numpy calls fewer than
        ``self(obs, act).astype(np.float64)``, which is what every other case gets,
        with its checks and errors.
        """
        fast = self._fast
        if (fast is not None and fast.bounded and obs.__class__ is np.ndarray
                and obs.dtype.kind == "f" and obs.ndim == 2 and obs.shape[1] == self.obs_dim
                and (act is None) is (self._act_name is None)
                and (act is None or (act.__class__ is np.ndarray and act.dtype.kind == "f"
                                     and act.shape == (obs.shape[0], self.act_dim)))):  # fmt: skip
            out = fast.values(obs, act)
            # Bounded terms keep |out| below 1e38, so out @ out cannot overflow: it is
            # NaN exactly when a reward is.
            if math.isfinite(out @ out):
                return out
            self._raise_nonfinite(np.flatnonzero(~np.isfinite(out)), out)
        return self(obs, act).astype(np.float64)

    def reward_one(self, obs: Any, act: Any = None) -> float:
        """Reward of one transition: the fast path the single-env wrapper uses.

        Copies into preallocated float32 buffers bound to the session once, so no
        array is allocated and no input is converted per call.

        Args:
            obs: the flattened next observation, shape ``(obs_dim,)`` (or one ``(1, obs_dim)`` row).
            act: the flattened action, shape ``(act_dim,)``, when :attr:`uses_action`.

        Returns:
            The reward as a Python float.

        Example:
            >>> import tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       weights=np.array([1.0, 2.0]), tanh=False)
            >>> RewardModel.load(p).reward_one(np.array([1.0, 1.0]))
            3.0

        Raises:
            ValueError: for a wrong shape, a missing ``act``, or a NaN/inf reward.
        """
        if self._fast is not None:
            value = self._fast.one(obs, act)
            if value is not None:  # None: a shape or type the slow path checks and names
                if not abs(value) <= _F32_MAX:  # NaN, inf, or inf as a float32 reward
                    with np.errstate(over="ignore"):
                        self._raise_nonfinite(np.array([0]), np.array([value], np.float32))
                return value
        self._obs1[0] = _one_row(obs, "obs", self.obs_dim)
        if self._act_name is not None:
            if act is None:
                raise ValueError(
                    f"`act` should be given: reward model {str(self.path)!r} uses actions "
                    f"(act_dim {self.act_dim}). Received None"
                )
            self._act1[0] = _one_row(act, "act", self.act_dim)
        if self._bound is not None:
            self._bound()
            value = float(self._out1.flat[0])
        else:
            value = float(self._infer(self._feed1).flat[0])
        if not math.isfinite(value):
            self._raise_nonfinite(np.array([0]), np.array([value]))
        return value

    def _bind(self, n: int) -> _Bound | None:
        """Bind float32 buffers for a batch of ``n`` to the session once.

        The bound OrtValues share memory with the numpy buffers, so a call is one C++
        ``run_with_iobinding``: no input conversion, no output allocation, about 3 us
        less than ``run`` on a 2x256 MLP. Uses onnxruntime internals (``_sess``,
        ``_iobinding``); returns None, and the plain path is used, if they are missing.
        """
        obs = np.zeros((n, self.obs_dim), np.float32)
        act = np.zeros((n, max(self.act_dim, 1)), np.float32)
        out = np.zeros((n,) + (1,) * (self._out_rank - 1), np.float32)
        try:
            binding = self._session.io_binding()
            values = [ort.OrtValue.ortvalue_from_numpy(a) for a in (obs, act, out)]
            binding.bind_ortvalue_input(self._obs_name, values[0])
            if self._act_name is not None:
                binding.bind_ortvalue_input(self._act_name, values[1])
            binding.bind_ortvalue_output(self._outputs[0], values[2])
            run = self._session._sess.run_with_iobinding
            native, options = binding._iobinding, ort.RunOptions()
        except Exception:  # pragma: no cover - depends on the onnxruntime version
            return None
        bound = _Bound(obs, act, out, lambda: run(native, options), (binding, values))
        self._batches[n] = bound
        return bound

    def _infer(self, feed: dict[str, np.ndarray]) -> np.ndarray:
        if self._run is not None:
            return self._run(self._outputs, feed, None)[0]
        return self._session.run(self._outputs, feed)[0]  # pragma: no cover

    def _raise_nonfinite(self, rows: np.ndarray, out: np.ndarray) -> None:
        shown = ", ".join(f"row {i}: {out[i]}" for i in rows[:5])
        raise ValueError(
            f"Reward model {str(self.path)!r} should return finite rewards. Received "
            f"{len(rows)} non-finite value(s) ({shown}); check the model's weights and the "
            f"observations it is given"
        )

    # ----------------------------------------------------------------- checks
    def check_spaces(self, env: Any) -> None:
        """Check that an env's observation (and action) space fits the model.

        Args:
            env: a :class:`gymnasium.Env` or :class:`gymnasium.vector.VectorEnv`.

        Example:
            >>> import gymnasium as gym, tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
            >>> RewardModel.load(p).check_spaces(gym.make("Pendulum-v1"))  # fits: no error
            >>> RewardModel.load(p).check_spaces(gym.make("CartPole-v1"))
            Traceback (most recent call last):
            ...
            ValueError: Reward model ... but env 'CartPole-v1' has `observation_space` ...

        Raises:
            ValueError: showing both sides when a space does not fit.
        """
        obs_space = getattr(env, "single_observation_space", None) or env.observation_space
        act_space = getattr(env, "single_action_space", None) or env.action_space
        env_name = _env_name(env)
        self._check_one("observations", "observation_space", self.obs_space, self.obs_dim,
                        obs_space, env_name)
        if self.uses_action:
            self._check_one("actions", "action_space", self.act_space, self.act_dim,
                            act_space, env_name)

    def _check_one(
        self, what: str, attr: str, want: dict | None, dim: int, space: spaces.Space, env_name: str
    ) -> None:
        try:
            have = space_to_json(space)
        except TypeError as e:
            raise ValueError(f"{env_name}'s `{attr}` cannot feed a reward model: {e}") from None
        have_dim = flat_dim(space)
        ok = have_dim == dim and (want is None or spaces_compatible(want, have))
        if not ok:
            shown = want if want is not None else f"of flattened size {dim}"
            raise ValueError(
                f"Reward model {str(self.path)!r} expects {what} {shown} (flattened size "
                f"{dim}), but {env_name} has `{attr}` {have} (flattened size {have_dim})"
            )

    # ------------------------------------------------------------ plumbing
    def __reduce__(self) -> tuple:
        # A session cannot be pickled; rebuild from the file (multiprocessing only;
        # gym-drex never stores models as pickles).
        # absolute, so a worker started in another folder finds the file
        return (_load_again, (type(self), str(self.path.absolute()), self._backend_request))

    def __repr__(self) -> str:
        return (
            f"RewardModel({str(self.path)!r}, id={self.id!r}, env_id={self.env_id!r}, "
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim}, backend={self.backend!r})"
        )


def _load_again(cls: type, path: str, backend: str) -> RewardModel:
    return cls.load(path, backend=backend)


def _backend_choice(backend: str | None) -> str:
    if backend is None:
        env = os.environ.get(BACKEND_ENV)
        if env is None or env == "":
            return "auto"
        if env not in BACKENDS:
            raise ValueError(f"`{BACKEND_ENV}` should be one of {BACKENDS}. Received {env!r}")
        return env
    if backend not in BACKENDS:
        raise ValueError(f"`backend` should be one of {BACKENDS} or None. Received {backend!r}")
    return backend


def _real_array(x: Any, name: str) -> np.ndarray:
    """``x`` as an array of booleans, integers or floats; ValueError naming ``name``."""
    try:
        arr = np.asarray(x)
    except (ValueError, TypeError) as e:  # ragged lists
        raise ValueError(
            f"`{name}` should be a real-valued array. Received {x!r:.80}: {e}"
        ) from None
    if arr.dtype.kind not in "biuf":
        raise ValueError(
            f"`{name}` should be a real-valued array (bool, int or float). Received dtype "
            f"{arr.dtype}" + (f": {x!r:.80}" if arr.dtype.kind == "O" else "")
        )
    return arr


def _one_row(x: Any, name: str, dim: int) -> np.ndarray:
    """``x`` as one real row of ``dim`` values (shape ``(dim,)`` or ``(1, dim)``).

    Assignment into a row buffer alone would broadcast a scalar and turn None into NaN.
    The wrappers' case (a real 1-D array of the right size) costs three attribute reads:
    this runs on every step of the single-env wrapper on onnxruntime.
    """
    if x.__class__ is np.ndarray and x.shape == (dim,) and x.dtype.kind in "biuf":
        return x
    arr = _real_array(x, name)
    if arr.shape not in ((dim,), (1, dim)):
        raise ValueError(f"`{name}` should have shape ({dim},). Received {arr.shape}")
    return arr.reshape(dim)


def _as_float(x: np.ndarray) -> np.ndarray:
    return x if x.dtype.kind == "f" else x.astype(np.float64)


_MAX_BOUND_BATCHES = 4
_F32_MAX = float(np.finfo(np.float32).max)


class _Bound(NamedTuple):
    """Buffers bound to a session for one batch size, and the call that runs it."""

    obs: np.ndarray
    act: np.ndarray
    out: np.ndarray
    run: Callable[[], Any]
    keep_alive: tuple


def _env_name(env: Any) -> str:
    # The unwrapped spec: reading a wrapper's `spec` would cache it before gym.make
    # sets the final one.
    spec = getattr(getattr(env, "unwrapped", env), "spec", None)
    if spec is not None and getattr(spec, "id", None):
        return f"env {spec.id!r}"
    return f"env {type(getattr(env, 'unwrapped', env)).__name__}"
