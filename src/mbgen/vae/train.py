"""Loss, training step, loop and checkpoints of the style-learner (SPEC §3; the stage is mbgen.stages.train).

The step is a pure function ``train_step(state, batch, key) -> (state, metrics)`` of a
`TrainState` (the NNX parameters split from their graph definition, the Optax state and the step
count). For speed, `Trainer.run_chunk` folds many steps into one compiled call with
``jax.lax.scan``: batches are drawn on the device from the augmented training set, so the host
only sees one call per chunk. Step t always uses the key ``fold_in(train_key, t)``, which makes a
run resumed from a checkpoint give the same result as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from mbgen.io.files import atomic_write, read_npz, write_npz
from mbgen.vae.data import (CONDITIONS, Standardizer, as_descriptors, augment_rotations, augment_stretches, orient_descriptors,
                            sample_batch_rows, scale_avatars)
from mbgen.vae.models import VAE
from mbgen.vae.settings import AnnealerConfig, AugmentConfig, NoveltyStopConfig, TrainConfig, VAEConfig

log = logging.getLogger(__name__)

__all__ = [
    "AnnealerConfig",
    "AugmentConfig",
    "NoveltyStopConfig",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "beta_schedule",
    "build_trainer",
    "vae_loss",
    "fit",
    "encode",
    "decode",
    "save_model",
    "load_model",
    "active_units",
]

CHECKPOINT_FORMAT = "mbgen.vae.checkpoint"
MODEL_FORMAT = "mbgen.vae.model"
FORMAT_VERSION = 1


def beta_schedule(step, annealer: AnnealerConfig):
    """β at (0-based) `step` for the annealer; works on ints and traced arrays.

    References
    ----------
    Paper §2.2 (distribution annealer), Fig. 3.
    """
    if not annealer.enabled:
        return jnp.ones_like(jnp.asarray(step, jnp.float32))
    t = jnp.asarray(step, jnp.float32)
    if annealer.schedule == "linear":
        beta = t / annealer.steps
    else:
        period = annealer.steps / annealer.cycles
        beta = jnp.mod(t, period) / (period * annealer.ratio)
        beta = jnp.where(t >= annealer.steps, 1.0, beta)
    return jnp.clip(beta, 0.0, 1.0)


def vae_loss(x, x_hat, mu, logvar, beta, recon_weight: float = 1.0):
    """Paper Eq. 2, averaged over the batch: returns (loss, reconstruction, KL).

    reconstruction = (1/d) Σ_k (x_k − x̂_k)²; KL = ½ Σ_j (μ_j² + σ_j² − ln σ_j² − 1) over the
    latent dimensions; loss = w · reconstruction + β · KL with w = `recon_weight` (1: exactly
    Eq. 2). On standardised inputs Eq. 2 prices one unit of reconstruction error like one nat of
    KL, which leaves most latent dimensions unused; w > 1 is the knob that studies this (it is the
    same as standardising to a spread of 1/√w).
    """
    recon = jnp.mean(jnp.mean((x - x_hat) ** 2, axis=-1))
    kl = jnp.mean(0.5 * jnp.sum(mu**2 + jnp.exp(logvar) - logvar - 1.0, axis=-1))
    return recon_weight * recon + beta * kl, recon, kl


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class TrainState:
    """Everything a step changes: NNX parameters (split from the graph), Optax state, step count."""

    params: Any
    opt_state: Any
    step: jax.Array


class Trainer:
    """Builds the jitted step and the scanned multi-step call for one model and training set.

    Parameters
    ----------
    vcfg : VAEConfig
    tcfg : TrainConfig
    data : ndarray of shape (M, n, 4)
        The (already augmented) training descriptors, unstandardised.
    standardizer : Standardizer
    cond : ndarray of shape (M, C), optional
        Their standardised conditions (`Standardizer.conditions`), for a conditional model.
    encode_once : bool
        Encode the M rows once per step and gather, when M < batch size and slots are not
        shuffled (the same gradient in exact arithmetic; False encodes every batch row, the
        benchmark's reference).
    """

    def __init__(self, vcfg: VAEConfig, tcfg: TrainConfig, data: np.ndarray, standardizer: Standardizer, cond=None,
                 encode_once: bool = True):
        self.vcfg, self.tcfg = vcfg, tcfg
        self.standardizer = standardizer
        self.data = jnp.asarray(data, jnp.float32)
        cond = np.zeros((len(data), 0), np.float32) if cond is None else np.asarray(cond, np.float32)
        if cond.shape != (len(data), vcfg.condition):
            raise ValueError(f"Trainer: conditions of shape {cond.shape} for {len(data)} descriptors and a model "
                             f"with condition size {vcfg.condition}")
        self.cond = jnp.asarray(cond)
        self.mean = jnp.asarray(standardizer.mean)
        self.std = jnp.asarray(standardizer.std)
        # With fewer training rows than a batch and no slot shuffling (a dozen parents, the default
        # augmentation), every batch repeats rows. The encoder is deterministic, so encoding each row
        # of the training set once and gathering gives the batch's μ and log σ² and, through the
        # gather's scatter-add, the same gradient as encoding the repeats: about a third fewer
        # FLOPs per step on 24 parents (experiments/bench). ε is still drawn per batch row.
        self.encode_rows = None
        if encode_once and not tcfg.augment.shuffle and len(data) < tcfg.batch_size:
            self.encode_rows = (self.data.reshape(len(data), -1) - self.mean) / self.std
        self.tx = optax.adam(tcfg.learning_rate)
        model = VAE(vcfg, rngs=nnx.Rngs(params=tcfg.seed))
        self.graphdef, params = nnx.split(model)
        self._init_params = params
        self.train_key = jax.random.fold_in(jax.random.key(tcfg.seed), 2)
        # identifies the training set in checkpoints, so a resume never mixes two data sets
        self.data_hash = hashlib.sha256(np.ascontiguousarray(data, np.float32).tobytes()).hexdigest()[:16]
        self.train_step = jax.jit(self._train_step, donate_argnums=0)
        self._chunks: dict[int, Callable] = {}

    def init_state(self) -> TrainState:
        params = jax.tree_util.tree_map(jnp.copy, self._init_params)
        return TrainState(params=params, opt_state=self.tx.init(params), step=jnp.zeros((), jnp.int32))

    def model(self, state: TrainState) -> VAE:
        return nnx.merge(self.graphdef, state.params)

    def loss_and_grads(self, params, batch, key, beta):
        """((loss, (reconstruction, KL)), ∂loss/∂params) of Eq. 2 on `batch` ((B, d) descriptors,
        (B, C) conditions, (B,) their rows of the training set), reparameterisation noise from `key`."""
        x, c, rows = batch

        def loss_fn(params):
            model = nnx.merge(self.graphdef, params)
            if self.encode_rows is None:
                mu, logvar = model.encode(x)
            else:
                mu, logvar = (m[rows] for m in model.encode(self.encode_rows))
            x_hat = model.decode(model.sample(mu, logvar, key), c)
            loss, recon, kl = vae_loss(x, x_hat, mu, logvar, beta, self.tcfg.recon_weight)
            return loss, (recon, kl)

        return jax.value_and_grad(loss_fn, has_aux=True)(params)

    def _train_step(self, state: TrainState, batch, key):
        """One Adam step on `batch` (as `loss_and_grads` takes it) with reparameterisation noise from `key`."""
        beta = beta_schedule(state.step, self.tcfg.annealer)
        (loss, (recon, kl)), grads = self.loss_and_grads(state.params, batch, key, beta)
        updates, opt_state = self.tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, "recon": recon, "kl": kl, "beta": beta}
        return TrainState(params, opt_state, state.step + 1), metrics

    def batch_and_key(self, step):
        """The batch and noise key of step `step` (deterministic in the seed and the step)."""
        k_batch, k_eps = jax.random.split(jax.random.fold_in(self.train_key, step))
        x, c, rows = sample_batch_rows(k_batch, self.data, self.tcfg.batch_size, shuffle=self.tcfg.augment.shuffle, mean=self.mean,
                                       std=self.std, cond=self.cond)
        if self.tcfg.condition_noise > 0:
            # a noisy condition cannot name its parent, so z must still carry the shape (a key of
            # its own, so the batches and ε are those of a run without noise)
            c = c + self.tcfg.condition_noise * jax.random.normal(jax.random.fold_in(k_batch, 7), c.shape, c.dtype)
        return (x, c, rows), k_eps

    def _chunk_fn(self, length: int) -> Callable:
        if length not in self._chunks:

            def chunk(state):
                def body(s, _):
                    batch, key = self.batch_and_key(s.step)
                    return self._train_step(s, batch, key)

                return jax.lax.scan(body, state, None, length=length)

            self._chunks[length] = jax.jit(chunk, donate_argnums=0)
        return self._chunks[length]

    def run_chunk(self, state: TrainState, length: int):
        """`length` steps in one compiled call; returns (state, metrics of shape (length,))."""
        return self._chunk_fn(int(length))(state)

    def plain_step(self, state: TrainState):
        """One step as its own compiled call (the baseline the scanned chunk is measured against)."""
        if not hasattr(self, "_plain"):
            self._plain = jax.jit(lambda s: self._train_step(s, *self.batch_and_key(s.step)), donate_argnums=0)
        return self._plain(state)


# ---------------------------------------------------------------------------------------------
# checkpoints and the saved model


def _flat(tree) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def _unflat(template, arrays: dict[str, np.ndarray], where: str, prefix: str):
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for path, leaf in leaves:
        name = prefix + jax.tree_util.keystr(path)
        if name not in arrays:
            raise ValueError(f"{where}: lacks array '{name}'; it was written by a different model or optimiser")
        arr = arrays[name]
        if arr.shape != np.shape(leaf):
            raise ValueError(
                f"{where}: array '{name}' has shape {arr.shape} but this model needs {np.shape(leaf)}; "
                "the file comes from another model size (check model.* in the config)"
            )
        out.append(jnp.asarray(arr, dtype=jnp.asarray(leaf).dtype))
    return jax.tree_util.tree_unflatten(treedef, out)


def _save_npz(path: Path, arrays: dict, header: dict) -> None:
    write_npz(path, arrays, header)


def _load_npz(path: Path, fmt: str) -> tuple[dict, dict]:
    return read_npz(path, fmt, FORMAT_VERSION, "VAE")


def save_checkpoint(path: Path, trainer: Trainer, state: TrainState, history: dict[str, np.ndarray]) -> Path:
    """Parameters, Optax state, step, training key and the history so far, in one atomic .npz."""
    arrays = {f"params{key}": val for key, val in _flat(state.params).items()}
    arrays.update({f"opt{key}": val for key, val in _flat(state.opt_state).items()})
    arrays.update({f"history/{key}": np.asarray(val) for key, val in history.items()})
    arrays["train_key"] = np.asarray(jax.random.key_data(trainer.train_key))
    header = {
        "format": CHECKPOINT_FORMAT,
        "version": FORMAT_VERSION,
        "step": int(state.step),
        "model": trainer.vcfg.to_dict(),
        "train": trainer.tcfg.to_dict(),
        "data": trainer.data_hash,
    }
    _save_npz(Path(path), arrays, header)
    return Path(path)


def load_checkpoint(path: Path, trainer: Trainer) -> tuple[TrainState, dict[str, np.ndarray]]:
    """Restore a `save_checkpoint` file into `trainer`'s state layout; clear errors on any mismatch."""
    path = Path(path)
    arrays, header = _load_npz(path, CHECKPOINT_FORMAT)
    if header.get("model") != trainer.vcfg.to_dict():
        raise ValueError(f"{path}: checkpoint is for model {header.get('model')}, not the configured {trainer.vcfg.to_dict()}")
    ours, theirs = trainer.tcfg.to_dict(), dict(header.get("train", {}))
    if header.get("data") != trainer.data_hash:
        # stretched copies are part of the training set: where either side has them, say how many
        copies = (int(ours["augment"]["stretches"]), int((theirs.get("augment") or {}).get("stretches", 0)))
        why = (f" (stretched copies are part of the training set: {copies[0]} of each grain here, {copies[1]} in the "
               "checkpoint; a set of at most small_set.stretch_max_parents scans is trained with small_set.stretches "
               "of them)") if any(copies) else ""
        raise ValueError(f"{path}: checkpoint was trained on a different training set; delete it to start afresh{why}")
    # the step count may grow on resume; anything else that changes the result must match
    # a key the checkpoint predates (novelty_stop; inside a block too, as novelty_stop.prior) counts
    # as its default, which it was trained with
    defaults = TrainConfig().to_dict()

    def saved(key):
        val = theirs.get(key, defaults[key])
        return {**defaults[key], **val} if isinstance(defaults[key], dict) and isinstance(val, dict) else val

    # novelty_stop off in both changes nothing, whatever its draw (which follows generate.*: a
    # resume with another generate.prior_scale trains the same)
    same = {"steps"} | ({"novelty_stop"} if not (ours["novelty_stop"]["enabled"] or saved("novelty_stop")["enabled"]) else set())

    def plain(key, val):
        # augment.stretch without stretched copies changes nothing either
        if key == "augment" and isinstance(val, dict) and not val.get("stretches"):
            return {a: b for a, b in val.items() if a != "stretch"}
        return val

    diff = sorted(key for key in ours if key not in same and plain(key, ours[key]) != plain(key, saved(key)))
    if diff:
        hint = ("; a set of at most small_set.max_parents scans is trained with small_set's inactive and novelty_stop"
                if {"inactive", "novelty_stop"} & set(diff) else "")
        raise ValueError(f"{path}: checkpoint was trained with different settings {diff}; delete it or restore them{hint}")
    template = trainer.init_state()
    params = _unflat(template.params, arrays, str(path), "params")
    opt_state = _unflat(template.opt_state, arrays, str(path), "opt")
    history = {key[len("history/"):]: val for key, val in arrays.items() if key.startswith("history/")}
    return TrainState(params, opt_state, jnp.asarray(header["step"], jnp.int32)), history


def active_units(mu, threshold: float = 0.01) -> int:
    """Latent dimensions whose posterior mean varies across the data: Var_x(μ_j) > threshold (Burda et al. 2016)."""
    return int(np.sum(np.var(np.asarray(mu), axis=0) > threshold))


class NoveltyCheck:
    """The copy rate of a fixed set of draws decoded by a model (`NoveltyStopConfig`), drawn as the
    generate stage draws them (`mbgen.generate.draw_clone_inputs`) from the model being trained:
    with an aggregate prior, around the parents' posteriors as the model encodes them at the check."""

    def __init__(self, trainer: Trainer, desc, ncfg: NoveltyStopConfig):
        self.key = jax.random.fold_in(jax.random.key(trainer.tcfg.seed), 5)
        st = trainer.standardizer
        desc = as_descriptors(desc, n_control=trainer.vcfg.n_control)
        self.desc = desc
        self.parents = orient_descriptors(desc)
        # the parents' sizes and conditions as the train stage saves them beside their latents
        _, reach, self.cond = st.parents(desc)
        self.log_reach = np.log(np.asarray(reach, np.float64))
        self.ncfg = ncfg
        self.trainer = trainer

    def __call__(self, state: TrainState) -> float:
        from mbgen.generate import decode_latents, draw_clone_inputs, reject_copies

        model, st, ns = self.trainer.model(state), self.trainer.standardizer, self.ncfg
        mu, logvar = encode(model, st, self.desc)
        z, reach, cond = draw_clone_inputs(st, self.key, ns.draws, self.trainer.vcfg.latent, prior=ns.prior,
                                           prior_scale=ns.prior_scale, factors=ns.factors, jitter=ns.factor_jitter,
                                           ridge=ns.factor_ridge, mu=mu, logvar=logvar, log_reach=self.log_reach,
                                           cond=self.cond)
        # as generation decodes (negative weights clipped) and filters them
        d = decode_latents(model, st, z, reach, cond)
        # an avatar with no weight left is no copy (generation rejects it as empty)
        live = d[..., 0].sum(axis=1) > 0
        if not live.any():
            return 0.0
        return float(reject_copies(d[live], self.parents, ns.copy_factor).sum() / len(d))


def build_trainer(desc, vcfg: VAEConfig, tcfg: TrainConfig, *, encode_once: bool = True) -> Trainer:
    """The parents → the trainer `fit` runs: principal frame (`orient_descriptors`), rotations,
    standardiser (size, slots, conditions) fitted on them, and the model's condition size set from it."""
    desc = orient_descriptors(as_descriptors(desc, n_control=vcfg.n_control))
    aug_key = jax.random.fold_in(jax.random.key(tcfg.seed), 1)
    aug = tcfg.augment
    data = augment_stretches(desc, jax.random.fold_in(aug_key, 2), aug.stretches, aug.stretch)
    data = augment_rotations(data, aug_key, aug.rotations)
    # the training set's conditions, computed once for the fit and the trainer (aspect_sphericity
    # meshes every avatar)
    raw = CONDITIONS[tcfg.condition](data) if tcfg.condition != "none" else None
    standardizer = Standardizer.fit(data, mode=tcfg.standardize, size=tcfg.size, slots=tcfg.slots, slot_radius=tcfg.slot_radius,
                                    condition=tcfg.condition, inactive=tcfg.inactive, raw_conditions=raw)
    # the condition's size follows from the standardizer (train.condition), not from model.*
    vcfg = dataclasses.replace(vcfg, condition=standardizer.condition_dim)
    return Trainer(vcfg, tcfg, standardizer.prepare(data)[0], standardizer, standardizer.conditions(data, raw),
                   encode_once=encode_once)


def fit(
    desc,
    vcfg: VAEConfig,
    tcfg: TrainConfig,
    *,
    checkpoint: Path | None = None,
    stop_at: int | None = None,
    progress_enabled: bool = False,
) -> tuple[Trainer, TrainState, dict[str, np.ndarray]]:
    """Train the style-learner on descriptors; resumes from `checkpoint` when that file exists.

    Parameters
    ----------
    desc : ndarray of shape (N, n, 4) or anything `as_descriptors` takes
        The parents, in their centred frames.
    vcfg, tcfg : VAEConfig, TrainConfig
    checkpoint : Path, optional
        Written every `tcfg.checkpoint_every` steps and at the end; read first if present.
    stop_at : int, optional
        Stop after this many steps in total (an interruption, for tests and time budgets).
    progress_enabled : bool

    Returns
    -------
    trainer, state, history
        history maps "step", "loss", "recon", "kl", "beta" to arrays of shape (steps,). With
        train.novelty_stop: "novelty_step" and "novelty_copy_rate" (one entry per check) and,
        once it stopped, "novelty_stopped" (the kept step; the state returned is that step's,
        the other arrays run on to the check that stopped it).
    """
    from mbgen.progress import progress

    trainer = build_trainer(desc, vcfg, tcfg)
    state, history = trainer.init_state(), {}
    if checkpoint is not None and Path(checkpoint).exists():
        state, history = load_checkpoint(Path(checkpoint), trainer)
        # refused rather than retrained: a model cannot be wound back, and silently starting
        # afresh would throw away what may be hours of training the user meant to keep
        if int(state.step) > tcfg.steps:
            raise ValueError(
                f"{checkpoint}: checkpoint at step {int(state.step)} > train.steps={tcfg.steps}; delete "
                f"{Path(checkpoint).parent} (or the checkpoint) to train {tcfg.steps} steps afresh, "
                f"or set train.steps>={int(state.step)}"
            )
        log.info("resuming from %s at step %d", checkpoint, int(state.step))
    total = tcfg.steps if stop_at is None else min(tcfg.steps, int(stop_at))
    ns = tcfg.novelty_stop
    if "novelty_stopped" in history:
        # a run the novelty check stopped is finished: its checkpoint holds the kept state
        total = int(state.step)
    start = int(state.step)
    # chunk boundaries fall on multiples of scan_steps and of checkpoint_every, so an interrupted
    # and resumed run compiles and runs the same chunks as an uninterrupted one
    bounds = sorted(
        {s for s in range(0, tcfg.steps, tcfg.scan_steps)}
        | ({s for s in range(0, tcfg.steps, tcfg.checkpoint_every)} if tcfg.checkpoint_every > 0 else set())
        | ({s for s in range(ns.every, tcfg.steps, ns.every)} if ns.enabled else set())
        | {tcfg.steps, total}
    )
    chunks = [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if a >= start and b <= total]
    parts = {key: [np.asarray(val)] for key, val in history.items()}
    # the bar counts optimiser steps (a resumed run starts where it stopped), not chunks
    bar = progress(None, desc="train", total=total, initial=start, unit="step", enabled=progress_enabled)
    check = NoveltyCheck(trainer, desc, ns) if ns.enabled and chunks else None
    # (step, a copy of the state) at the last check under max_copy_rate; not in the checkpoint, so a
    # run resumed between checks keeps its first check's state if that one already fails
    kept = None
    for a, b in chunks:
        state, metrics = trainer.run_chunk(state, b - a)
        bar.update(b - a)
        parts.setdefault("step", []).append(np.arange(a, b))
        for key, val in metrics.items():
            parts.setdefault(key, []).append(np.asarray(val))
        stop = False
        if check is not None and (b % ns.every == 0 or b == total):
            rate = check(state)
            parts.setdefault("novelty_step", []).append(np.array([b]))
            parts.setdefault("novelty_copy_rate", []).append(np.array([rate]))
            log.info("novelty check at step %d: %.1f %% of %d prior draws copy a parent", b, 100 * rate, ns.draws)
            if rate <= ns.max_copy_rate or kept is None:
                # the state is donated to the next chunk, so the kept one is a copy
                kept = (b, jax.tree_util.tree_map(jnp.copy, state))
            if rate > ns.max_copy_rate:
                stop = True
                state = kept[1]
                parts["novelty_stopped"] = [np.array([kept[0]])]
                log.info("novelty check: %.1f %% > %.1f %%, stopped; the model of step %d is kept", 100 * rate,
                         100 * ns.max_copy_rate, kept[0])
        if checkpoint is not None and (stop or (tcfg.checkpoint_every > 0 and b % tcfg.checkpoint_every == 0) or b == total):
            save_checkpoint(Path(checkpoint), trainer, state, {key: np.concatenate(v) for key, v in parts.items()})
        if stop:
            break
    bar.close()
    history = {key: np.concatenate(v) for key, v in parts.items()}
    trainer.steps_run = int(state.step) - start
    return trainer, state, history


def encode(model: VAE, standardizer: Standardizer, desc) -> tuple[np.ndarray, np.ndarray]:
    """Posterior (μ, log σ²) of descriptors (N, n, 4), each of shape (N, latent).

    Descriptors are first put in their principal frame (`orient_descriptors`) and, for a size-factored
    model, at unit reach, and for a slot-matched one with slots matched to the template, as in
    training (`Standardizer.prepare`, which also gives their reaches).
    """
    x, _ = standardizer.prepare(orient_descriptors(desc))
    x = standardizer.transform(np.asarray(x, np.float32).reshape(len(desc), -1))
    mu, logvar = _encode_jit(model, jnp.asarray(x))
    return np.asarray(mu), np.asarray(logvar)


def decode(model: VAE, standardizer: Standardizer, z, reach=None, cond=None) -> np.ndarray:
    """Latents (N, latent) → descriptors (N, n, 4), standardisation undone.

    A size-factored model decodes shapes at unit reach; `reach` (N,) or a scalar scales them to
    physical size (see `Standardizer.sample_reach` and `Standardizer.prepare`). A joint model
    decodes physical descriptors and `reach` must be None. A conditional model needs `cond`
    (N, C): standardised conditions, drawn (`Standardizer.sample_conditions`) or a parent's
    (`Standardizer.conditions`).
    """
    z = jnp.asarray(z, jnp.float32)
    if model.cfg.condition:
        if cond is None:
            raise ValueError(f"decode: this model is conditioned on the grains' {standardizer.condition} "
                             f"(train.condition); pass cond of shape (N, {model.cfg.condition})")
        c = jnp.broadcast_to(jnp.asarray(cond, jnp.float32), (z.shape[0], model.cfg.condition))
        x = np.asarray(_decode_cond_jit(model, z, c))
    else:
        x = np.asarray(_decode_jit(model, z))
    desc = standardizer.inverse(x).reshape(len(x), -1, 4)
    if reach is None:
        return desc
    if standardizer.size == "joint":
        raise ValueError("decode: this model decodes physical sizes (train.size=joint); reach must be None")
    return scale_avatars(desc, reach)


@nnx.jit
def _encode_jit(model, x):
    return model.encode(x)


@nnx.jit
def _decode_jit(model, z):
    return model.decode(z)


@nnx.jit
def _decode_cond_jit(model, z, c):
    return model.decode(z, c)


def save_model(folder: Path, model: VAE, standardizer: Standardizer, meta: dict, latents: dict | None = None) -> Path:
    """Write what `generate` needs: the model, and of the training data only the parents' latents and descriptors.

    Files: ``weights.npz`` (parameters by name), ``standardizer.npz``, ``config.json`` (model sizes,
    units, training summary) and, when given, ``latents.npz`` (the parents' names, μ and log σ²,
    reaches and conditions, used for latent arithmetic and attribute directions, and their
    descriptors, the reference of generate's copy filter).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _, params = nnx.split(model)
    _save_npz(folder / "weights.npz", {f"params{k}": v for k, v in _flat(params).items()},
              {"format": MODEL_FORMAT, "version": FORMAT_VERSION, "model": model.cfg.to_dict()})
    standardizer.save(folder / "standardizer.npz")
    if latents is not None:
        _save_npz(folder / "latents.npz", dict(latents), {"format": "mbgen.vae.latents", "version": FORMAT_VERSION})
    config = {"format": MODEL_FORMAT, "version": FORMAT_VERSION, "model": model.cfg.to_dict(), **meta}
    atomic_write(folder / "config.json", lambda t: Path(t).write_text(json.dumps(config, indent=1, default=str)))
    return folder


def load_model(folder: Path, expect: VAEConfig | None = None) -> tuple[VAE, Standardizer, dict]:
    """Read a `save_model` folder: (model, standardizer, config dict).

    `expect`, when given, must equal the saved model's sizes (a clear error otherwise); its
    condition size is not compared, it follows from the saved standardizer (`train.condition`).
    """
    folder = Path(folder)
    cfg_path = folder / "config.json"
    if not cfg_path.exists():
        raise FileNotFoundError(f"{cfg_path}: no saved model here (expected config.json, weights.npz, standardizer.npz)")
    config = json.loads(cfg_path.read_text())
    if config.get("format") != MODEL_FORMAT:
        raise ValueError(f"{cfg_path}: format '{config.get('format')}' is not '{MODEL_FORMAT}'")
    vcfg = VAEConfig(**config["model"])
    if expect is not None and dataclasses.replace(expect, condition=vcfg.condition) != vcfg:
        raise ValueError(f"{folder}: saved model has sizes {vcfg.to_dict()}, the config asks for {expect.to_dict()}")
    arrays, header = _load_npz(folder / "weights.npz", MODEL_FORMAT)
    model = VAE(vcfg, rngs=nnx.Rngs(0))
    graphdef, template = nnx.split(model)
    params = _unflat(template, arrays, str(folder / "weights.npz"), "params")
    model = nnx.merge(graphdef, params)
    standardizer = Standardizer.load(folder / "standardizer.npz")
    if standardizer.mean.shape != (vcfg.d,):
        raise ValueError(f"{folder / 'standardizer.npz'}: has size {standardizer.mean.shape}, model input is {vcfg.d}")
    if standardizer.condition_dim != vcfg.condition:
        raise ValueError(f"{folder / 'standardizer.npz'}: holds a condition of size {standardizer.condition_dim} "
                         f"('{standardizer.condition}'), the model reads {vcfg.condition}")
    return model, standardizer, config


def write_history_csv(path: Path, history: dict[str, np.ndarray]) -> Path:
    cols = ["step", "loss", "recon", "kl", "beta"]
    rows = np.stack([np.asarray(history[c], np.float64) for c in cols], axis=1)
    text = ",".join(cols) + "\n" + "".join(f"{int(r[0])},{r[1]:.7g},{r[2]:.7g},{r[3]:.7g},{r[4]:.7g}\n" for r in rows)
    atomic_write(Path(path), lambda t: Path(t).write_text(text))
    return Path(path)
