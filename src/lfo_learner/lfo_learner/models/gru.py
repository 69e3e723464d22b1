"""Behaviour cloning with a GRU: a modern recurrent baseline next to the paper's models (optional).

Input at step t: x_t with every feature one-hot (``x_encoding="onehot"``, binary ones too) and the one-hot
previous action y_{t-1} (zeros at the episode start); a GRU of ``hidden`` units; a linear softmax head gives
p(y_t | x_1..t, y_1..t-1). Training uses PyTorch (CPU), Adam and truncated back-propagation through time,
for a fixed number of epochs, seeded, one thread and deterministic kernels, so that a fit is reproducible
(no wall-clock budget). PyTorch is optional: this module imports without
it, :func:`gru_available` says whether it is there, and only ``fit`` needs it. The fitted weights are
kept as numpy arrays and the filter steps the GRU in numpy, so a saved model predicts without torch.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError, ModelUnavailableError, TraceMismatchError
from lfo_learner.models.base import Filter, Model, Progress, TraceModelMixin, check_positive_float, check_positive_int
from lfo_learner.models.window import feature_bits

TORCH_REQUIREMENT = "torch==2.13.0"
#: How x_t enters the network: every feature one-hot, or binary features as one 0/1 input (wider ones one-hot).
X_ENCODINGS: tuple[str, ...] = ("onehot", "bits")
#: Learning-rate schedules over the fixed epoch budget.
SCHEDULES: tuple[str, ...] = ("constant", "cosine")
_WEIGHTS = ("weight_ih", "weight_hh", "bias_ih", "bias_hh", "out_weight", "out_bias")


def gru_available() -> bool:
    """Whether PyTorch imports here (needed to *train* a GRU, not to use a trained one)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def _import_torch():
    try:
        import torch
    except ImportError as exc:
        raise ModelUnavailableError(
            "training the 'gru' model needs PyTorch, which is not installed: "
            f"run `.venv/bin/pip install {TORCH_REQUIREMENT}` (CPU build), or pick another --model"
        ) from exc
    return torch


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class GRUFilter(Filter):
    """Online GRU in numpy: the hidden state advances when :meth:`update` confirms the step."""

    def __init__(self, model: GRUModel) -> None:
        self._m = model
        self.reset()

    def reset(self) -> None:
        self._h = np.zeros(int(self._m.hidden))
        self._prev_y: int | None = None
        self._pending: np.ndarray | None = None

    def predict(self, x: np.ndarray) -> np.ndarray:
        m = self._m
        x = m._check_x(x)
        prev = np.zeros(m.n_actions_)
        if self._prev_y is not None:
            prev[self._prev_y] = 1.0
        inp = np.concatenate([m._x_inputs(x[None, :])[0], prev])
        gi = m.weight_ih_ @ inp + m.bias_ih_
        self._pending = m._cell(gi, self._h)
        return _softmax(m.out_weight_ @ self._pending + m.out_bias_)

    def update(self, y: int) -> None:
        if self._pending is None:
            raise RuntimeError("update() called before predict() for this step")
        if not 0 <= int(y) < self._m.n_actions_:
            raise TraceMismatchError(f"action {y} outside 0..{self._m.n_actions_ - 1}")
        self._h, self._prev_y, self._pending = self._pending, int(y), None


class GRUModel(TraceModelMixin, Model):
    """GRU behaviour cloning.

    Parameters
    ----------
    hidden: GRU units.
    epochs: full-batch Adam steps (a fixed budget; see :meth:`fit` for the timing).
    lr: Adam learning rate.  chunk: truncated-BPTT segment length in steps.
    clip: gradient-norm clipping.  seed: initialisation seed (fits are reproducible).
    threads: torch CPU threads during fit (1 is fastest for a network this small; restored afterwards).
    x_encoding: ``onehot`` (every feature one-hot) or ``bits`` (binary features as one 0/1 input).
    schedule: learning rate ``constant``, or ``cosine`` (annealed from lr to lr / 20 over the epochs).

    The defaults are the recommended configuration (``DEFAULTS["gru"]`` stays empty): chosen by leave-one-map-out
    on seeded development maps (never the test maps; ZZ, SEQ, EXP, STR), where one-hot perceptions, a cosine
    schedule from lr 0.02 and 100 epochs beat the earlier bits / constant 0.01 / 150 epochs by 1.8-3.3 points on
    average over two seeds (ZZ +4.6 to +7.9, SEQ up to +4.6) with fewer epochs; burn-in prefixes on the segments
    hurt ZZ. 64 hidden units instead of 32: +0.77 on average over four development seeds (85.42 -> 86.19 %, ZZ
    +1.9 and +2.4 on each pair of seeds) at 1.6x the fit time; 128 units, 200 epochs, 100-step segments and the
    full-trace, constant-lr 0.01 setting of a reference GRU (ZZ 74.5 against 81.9, 10x the time) scored lower.

    Fitted (numpy, PyTorch's layout and gate order r, z, n): ``weight_ih_`` (3H, D), ``weight_hh_`` (3H, H),
    ``bias_ih_``, ``bias_hh_`` (3H,), ``out_weight_`` (A, H), ``out_bias_`` (A,).
    """

    kind = "gru"
    _fitted_attributes = ("x_cards_", "n_actions_", "out_bias_")

    def __init__(
        self,
        hidden: int = 64,
        epochs: int = 100,
        lr: float = 0.02,
        chunk: int = 50,
        clip: float = 1.0,
        seed: int = 0,
        threads: int = 1,
        x_encoding: str = "onehot",
        schedule: str = "cosine",
    ) -> None:
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.chunk = chunk
        self.clip = clip
        self.seed = seed
        self.threads = threads
        self.x_encoding = x_encoding
        self.schedule = schedule

    def _validate(self) -> None:
        check_positive_int("hidden", self.hidden)
        check_positive_int("epochs", self.epochs)
        check_positive_float("lr", self.lr)
        check_positive_int("chunk", self.chunk)
        check_positive_float("clip", self.clip)
        check_positive_int("seed", self.seed, minimum=0)
        check_positive_int("threads", self.threads)
        if self.x_encoding not in X_ENCODINGS:
            raise ModelConfigError(f"x_encoding must be one of {', '.join(X_ENCODINGS)}, got {self.x_encoding!r}")
        if self.schedule not in SCHEDULES:
            raise ModelConfigError(f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}")

    def _x_inputs(self, x: np.ndarray) -> np.ndarray:
        """The perception part of the input, (T, Dx) float64 (see ``x_encoding``)."""
        if self.x_encoding == "bits":
            return feature_bits(x, self.x_cards_)
        x = np.asarray(x, dtype=np.int64)
        return np.concatenate([np.eye(c)[x[:, f]] for f, c in enumerate(self.x_cards_)], axis=1)

    def inputs(self, trace: Trace) -> np.ndarray:
        """GRU inputs of every step (T, D): x_t (see ``x_encoding``) and one-hot y_{t-1}."""
        bits = self._x_inputs(trace.x)
        prev = np.zeros((len(trace), self.n_actions_))
        if len(trace) > 1:
            prev[np.arange(1, len(trace)), trace.executed_actions()[:-1]] = 1.0  # executed, not the label
        return np.concatenate([bits, prev], axis=1)

    # --- fit -----------------------------------------------------------------------------------------------
    def _segments(self, traces: Sequence[Trace]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Traces cut into ``chunk``-step segments, one batch row each: X (S, L, D), Y (S, L), mask (S, L), and
        for each segment the row of the segment before it in the same trace (-1 at a trace start)."""
        L = int(self.chunk)
        xs, ys, ms, prev = [], [], [], []
        for tr in traces:
            f = self.inputs(tr)
            for s0 in range(0, len(tr), L):
                n = min(L, len(tr) - s0)
                x = np.zeros((L, f.shape[1]), dtype=np.float32)
                y = np.zeros(L, dtype=np.int64)
                m = np.zeros(L, dtype=np.float32)
                x[:n], y[:n], m[:n] = f[s0 : s0 + n], tr.y[s0 : s0 + n], 1.0
                prev.append(len(xs) - 1 if s0 else -1)
                xs.append(x)
                ys.append(y)
                ms.append(m)
        return np.stack(xs), np.stack(ys), np.stack(ms), np.asarray(prev, dtype=np.int64)

    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> GRUModel:
        """Truncated BPTT with stored states: every ``chunk``-step segment of every trace is one batch row,
        started from the state in which the previous epoch left the segment before it (zero at a trace start).

        Why: the GRU's cost is its sequential length, not its batch size; running all segments side by side
        makes an epoch ``chunk`` steps long instead of a whole trace, and the stored states carry the memory
        across segment borders (they become exact as training settles). One Adam step per epoch, full batch.
        The defaults (100 epochs, 50-step segments, 1 thread) fit 6 x 1000 steps in about 4 s of CPU (measured on
        a busy 2-core machine); plain stateful TBPTT over whole traces is about 10x slower per epoch.
        """
        torch = _import_torch()
        t0 = time.perf_counter()
        self._validate()
        _, A = self._record_traces(traces)
        H = int(self.hidden)
        X, Y, M, prev = self._segments(traces)
        n_valid = float(M.sum())
        threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
        torch.set_num_threads(int(self.threads))
        torch.use_deterministic_algorithms(True)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(self.seed))
                gru = torch.nn.GRU(X.shape[2], H, batch_first=True)
                head = torch.nn.Linear(H, A)
                params = list(gru.parameters()) + list(head.parameters())
                opt = torch.optim.Adam(params, lr=float(self.lr))
                sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, int(self.epochs), eta_min=float(self.lr) / 20)
                         if self.schedule == "cosine" else None)
                xt, yt, mt = torch.from_numpy(X), torch.from_numpy(Y), torch.from_numpy(M)
                has_prev = torch.from_numpy(prev >= 0)
                prev_idx = torch.from_numpy(np.maximum(prev, 0))
                last = torch.zeros(len(X), H)  # final state of each segment in the previous epoch
                loss_v = float("nan")
                for epoch in range(int(self.epochs)):
                    h0 = torch.where(has_prev[:, None], last[prev_idx], torch.zeros(()))
                    out, hn = gru(xt, h0[None])
                    nll = torch.nn.functional.cross_entropy(head(out).reshape(-1, A), yt.reshape(-1), reduction="none")
                    loss = (nll * mt.reshape(-1)).sum() / n_valid
                    opt.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(params, float(self.clip))
                    opt.step()
                    if sched is not None:
                        sched.step()
                    last = hn[0].detach()
                    loss_v = loss.item()
                    if progress is not None and (epoch + 1) % 10 == 0:
                        progress(f"epoch {epoch + 1}/{self.epochs}: loss {loss_v:.4f}", (epoch + 1) / self.epochs)
        finally:
            torch.set_num_threads(threads)
            torch.use_deterministic_algorithms(deterministic)
        with torch.no_grad():
            self.weight_ih_ = gru.weight_ih_l0.double().numpy().copy()
            self.weight_hh_ = gru.weight_hh_l0.double().numpy().copy()
            self.bias_ih_ = gru.bias_ih_l0.double().numpy().copy()
            self.bias_hh_ = gru.bias_hh_l0.double().numpy().copy()
            self.out_weight_ = head.weight.double().numpy().copy()
            self.out_bias_ = head.bias.double().numpy().copy()
        self.fit_stats_ = {
            "n_traces": len(traces),
            "n_steps": int(n_valid),
            "final_loss": loss_v,
            "segments": int(len(X)),
            "epochs": int(self.epochs),
            "torch_version": torch.__version__,
            "fit_seconds": time.perf_counter() - t0,
        }
        return self

    # --- prediction ----------------------------------------------------------------------------------------
    def _cell(self, gi: np.ndarray, h: np.ndarray) -> np.ndarray:
        """One GRU step given the input projection gi = W_ih x + b_ih (PyTorch's equations)."""
        H = int(self.hidden)
        gh = self.weight_hh_ @ h + self.bias_hh_
        r = _sigmoid(gi[:H] + gh[:H])
        z = _sigmoid(gi[H : 2 * H] + gh[H : 2 * H])
        n = np.tanh(gi[2 * H :] + r * gh[2 * H :])
        return (1.0 - z) * n + z * h

    def hidden_states(self, trace: Trace) -> np.ndarray:
        """h_t after consuming step t, (T, hidden), in numpy."""
        self._check_fitted()
        self._check_trace(trace)
        gi_all = self.inputs(trace) @ self.weight_ih_.T + self.bias_ih_
        h = np.zeros(int(self.hidden))
        out = np.empty((len(trace), int(self.hidden)))
        for t in range(len(trace)):
            h = self._cell(gi_all[t], h)
            out[t] = h
        return out

    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """Whole-trace filtering (same numbers as stepping :meth:`make_filter`)."""
        return _softmax(self.hidden_states(trace) @ self.out_weight_.T + self.out_bias_)

    def make_filter(self) -> GRUFilter:
        self._check_fitted()
        return GRUFilter(self)

    # --- persistence ---------------------------------------------------------------------------------------
    def get_arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        return {name: getattr(self, name + "_") for name in _WEIGHTS}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore the weights; shapes are checked against hidden, the features and n_actions_."""
        self._validate()
        missing = set(_WEIGHTS) - set(arrays)
        if missing:
            raise ValueError(f"missing arrays {sorted(missing)}")
        H, A = int(self.hidden), int(self.n_actions_)
        D = self._x_inputs(np.zeros((1, len(self.x_cards_)), dtype=np.int64)).shape[1] + A
        shapes = {
            "weight_ih": (3 * H, D),
            "weight_hh": (3 * H, H),
            "bias_ih": (3 * H,),
            "bias_hh": (3 * H,),
            "out_weight": (A, H),
            "out_bias": (A,),
        }
        for name, shape in shapes.items():
            if np.shape(arrays[name]) != shape:
                raise ValueError(f"{name} has shape {np.shape(arrays[name])}, expected {shape}")
        for name in _WEIGHTS:
            setattr(self, name + "_", np.asarray(arrays[name], dtype=np.float64))
