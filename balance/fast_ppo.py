"""rsl-rl's PPO with a mini-batch loop that never waits for the GPU (``ppo_update: sync_free``).

rsl-rl 5.5.1's ``PPO.update`` synchronises the host with the device at least twice per mini-batch: the adaptive
learning-rate schedule compares the mini-batch's KL divergence with ``desired_kl`` in Python (a ``.item()``-like
read) before the optimizer step, and every loss is read back with ``.item()`` after it. Each read drains the
GPU's queue, so the CPU launches the next mini-batch's ~hundreds of small kernels onto an idle GPU.

:class:`SyncFreePPO` runs the same update with the schedule on the device: the learning rate is a float64 tensor
(the same arithmetic as rsl-rl's Python floats: ``/ 1.5`` or ``* 1.5``, clamped to [1e-5, 1e-2]) whose float32
copy drives a *fused* Adam, which takes a tensor learning rate; the losses are summed on the device. The host reads the
learning rate and the three mean losses once, at the end of the update. The mini-batches are those of
``RolloutStorage.mini_batch_generator`` (one ``torch.randperm`` per update, as rsl-rl draws it), the losses,
clipping and normalizer updates rsl-rl's. What differs is rounding only: fused Adam orders its arithmetic
differently from the default (foreach) Adam (``tests/test_fast_ppo.py`` bounds the difference).

Under torchrun (:mod:`balance.distributed`) it averages the gradients of every mini-batch over the ranks before
clipping them, and the KL divergence of the adaptive schedule, as rsl-rl's update does; both stay on the device
(NCCL queues them on the stream), and every rank computes the same learning rate from the same mean KL.
Configurations this does not cover (RND, symmetry, recurrent models) fall back to rsl-rl's update.
Checkpoints are rsl-rl's: the optimizer is an ``torch.optim.Adam`` whose learning rate is a float between
updates, so runs resume with either update.
"""

from __future__ import annotations

from itertools import chain

import torch
from rsl_rl.algorithms import PPO

#: rsl-rl's bounds and factor of the adaptive schedule (rsl_rl/algorithms/ppo.py, PPO.update)
LR_MIN, LR_MAX, LR_FACTOR = 1e-5, 1e-2, 1.5


#: rl_games' soft bound of the policy mean (its bounds loss; the env clips actions to [-1, 1])
SOFT_BOUND = 1.1


def bounds_loss(mean: torch.Tensor) -> torch.Tensor:
    """rl_games' action-bounds loss (``a2c_continuous``, as fixed in rl_games 1.3; before, a sign error made it
    ``(mean - SOFT_BOUND)^2`` everywhere, and which version the reference ran is not stated): per sample the squared
    excess of each action's mean beyond [-SOFT_BOUND, SOFT_BOUND], summed over the actions; the mean over the
    mini-batch. Without it nothing keeps a mean the env clips from drifting further out (the clipped action no
    longer changes)."""
    over = torch.clamp_min(mean - SOFT_BOUND, 0.0).square() + torch.clamp_max(mean + SOFT_BOUND, 0.0).square()
    return over.sum(dim=-1).mean()


class SyncFreePPO(PPO):
    """:class:`rsl_rl.algorithms.PPO` whose :meth:`update` reads from the device once, at its end; with
    ``bounds_loss_coef`` > 0 its loss adds that weight times :func:`bounds_loss` of the policy mean."""

    bounds_loss_coef = 0.0

    def __init__(self, *args, bounds_loss_coef: float = 0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.bounds_loss_coef = float(bounds_loss_coef)  # rl_games' bounds loss (bounds_loss below); 0: off
        params = list(chain(self.actor.parameters(), self.critic.parameters()))
        if type(self.optimizer) is not torch.optim.Adam:
            raise ValueError(f"ppo_update=sync_free needs rsl-rl's Adam optimizer, got {type(self.optimizer).__name__}")
        self.optimizer = torch.optim.Adam(params, lr=self.learning_rate, fused=True)

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's load; a loaded optimizer state takes the saved run's Adam flags (foreach, fused), so set them
        back to fused Adam (the one that takes a tensor learning rate) with its step counters on the device."""
        out = super().load(loaded_dict, load_cfg, strict)
        for g in self.optimizer.param_groups:
            g["fused"], g["foreach"], g["capturable"] = True, None, False
            for p in g["params"]:
                state = self.optimizer.state.get(p) or {}
                if "step" in state:
                    state["step"] = state["step"].to(device=p.device, dtype=torch.float32)
        return out

    def _schedule(self, kl_mean: torch.Tensor, lr: torch.Tensor, lr32: torch.Tensor) -> None:
        """rsl-rl's adaptive learning-rate step on the device: ``lr`` (float64) in place, ``lr32`` its copy."""
        up = kl_mean > self.desired_kl * 2.0
        down = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
        lr.copy_(
            torch.where(
                up,
                torch.clamp(lr / LR_FACTOR, min=LR_MIN),
                torch.where(down, torch.clamp(lr * LR_FACTOR, max=LR_MAX), lr),
            )
        )
        lr32.copy_(lr)

    def _losses(self, log_prob, old_log_prob, adv, values, old_values, returns, entropy, mean):
        """rsl-rl's PPO losses of one mini-batch, plus ``bounds_loss_coef`` x :func:`bounds_loss` of the policy
        ``mean``: the total, and (value, surrogate, entropy, bounds) detached for the update's device sums."""
        ratio = torch.exp(log_prob - torch.squeeze(old_log_prob))
        a = torch.squeeze(adv)
        c = self.clip_param
        surrogate_loss = torch.max(-a * ratio, -a * torch.clamp(ratio, 1.0 - c, 1.0 + c)).mean()
        if self.use_clipped_value_loss:
            v_clipped = old_values + (values - old_values).clamp(-c, c)
            value_loss = torch.max((values - returns).pow(2), (v_clipped - returns).pow(2)).mean()
        else:
            value_loss = (returns - values).pow(2).mean()
        loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()
        bounds = bounds_loss(mean) if self.bounds_loss_coef > 0.0 else torch.zeros_like(value_loss)
        loss = loss + self.bounds_loss_coef * bounds
        return loss, torch.stack([value_loss, surrogate_loss, entropy.mean(), bounds]).detach().float()

    def _step_optimizer(self, loss, actor, critic, set_to_none: bool) -> None:
        self.optimizer.zero_grad(set_to_none=set_to_none)
        loss.backward()
        if self.is_multi_gpu:  # the mean gradient of all ranks' mini-batches (rsl-rl's bucketed all-reduce)
            self.reduce_parameters()
        torch.nn.utils.clip_grad_norm_(actor.parameters(), self.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(critic.parameters(), self.max_grad_norm)
        self.optimizer.step()

    def _covered(self) -> bool:
        return not (self.rnd or self.symmetry or self.actor.is_recurrent or self.critic.is_recurrent)

    def _mean_kl(self, kl: torch.Tensor) -> torch.Tensor:
        """The mini-batch's mean KL divergence; under torchrun its mean over the ranks (each rank's mini-batch
        has the same size), which every rank turns into the same learning rate."""
        kl_mean = torch.mean(kl)
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean /= self.gpu_world_size
        return kl_mean

    def _mini_batch_size(self) -> int:
        return self.storage.num_envs * self.storage.num_transitions_per_env // self.num_mini_batches

    def _flat_storage(self) -> dict:
        """The rollout as ``RolloutStorage.mini_batch_generator`` flattens it (steps x envs in one axis)."""
        st = self.storage
        return {
            "obs": st.observations.flatten(0, 1),
            "actions": st.actions.flatten(0, 1),
            "values": st.values.flatten(0, 1),
            "returns": st.returns.flatten(0, 1),
            "log_prob": st.actions_log_prob.flatten(0, 1),
            "advantages": st.advantages.flatten(0, 1),
            "params": tuple(p.flatten(0, 1) for p in st.distribution_params),
        }

    def _finish(self, sums: torch.Tensor) -> dict[str, float]:
        """rsl-rl's end of an update: the normalizers learn the rollout, the mean losses (the update's one read
        of them), the storage is cleared."""
        obs_all = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs_all)
        self.critic.update_normalization(obs_all)
        value, surrogate, ent, bounds = (sums / (self.num_learning_epochs * self.num_mini_batches)).tolist()
        self.storage.clear()
        out = {"value": value, "surrogate": surrogate, "entropy": ent}
        return {**out, "bounds": bounds} if self.bounds_loss_coef > 0.0 else out

    def update(self) -> dict[str, float]:
        if not self._covered():
            return super().update()
        mbs = self._mini_batch_size()
        indices = torch.randperm(self.num_mini_batches * mbs, requires_grad=False, device=self.device)
        b = self._flat_storage()

        adaptive = self.desired_kl is not None and self.schedule == "adaptive"
        lr = torch.tensor(self.learning_rate, dtype=torch.float64, device=self.device)  # the schedule's value
        lr32 = lr.float()  # what Adam reads at every step (fused CUDA Adam takes a float32 tensor)
        groups = self.optimizer.param_groups
        for g in groups:
            g["lr"] = lr32
        sums = torch.zeros(4, dtype=torch.float32, device=self.device)  # value, surrogate, entropy, bounds
        try:
            for _ in range(self.num_learning_epochs):
                for i in range(self.num_mini_batches):
                    idx = indices[i * mbs : (i + 1) * mbs]
                    obs = b["obs"][idx]
                    adv = b["advantages"][idx]
                    if self.normalize_advantage_per_mini_batch:
                        with torch.no_grad():
                            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    with torch.amp.autocast(
                        device_type=torch.device(self.device).type,
                        enabled=self.use_mixed_precision,
                        dtype=torch.bfloat16,
                    ):
                        self.actor(obs, stochastic_output=True)
                        log_prob = self.actor.get_output_log_prob(b["actions"][idx])
                        values = self.critic(obs)
                        params = self.actor.output_distribution_params
                        entropy = self.actor.output_entropy
                        if adaptive:
                            with torch.no_grad():
                                kl = self.actor.get_kl_divergence(tuple(p[idx] for p in b["params"]), params)
                                self._schedule(self._mean_kl(kl), lr, lr32)
                        loss, stats = self._losses(
                            log_prob,
                            b["log_prob"][idx],
                            adv,
                            values,
                            b["values"][idx],
                            b["returns"][idx],
                            entropy,
                            params[0],
                        )
                    self._step_optimizer(loss, self.actor, self.critic, set_to_none=True)
                    sums += stats
        finally:
            self.learning_rate = float(lr)  # the one read of the update (with the losses in _finish)
            for g in groups:
                g["lr"] = self.learning_rate
        return self._finish(sums)


class GraphPPO(SyncFreePPO):
    """``ppo_update: graph``: the sync-free update with one mini-batch step (forward, losses, backward, gradient
    clipping, the adaptive learning rate, a capturable fused Adam step) recorded once as a CUDA graph and replayed
    ``num_learning_epochs x num_mini_batches`` times per update, the mini-batch indices copied into the graph's
    index buffer before each replay. CUDA only, one process; elsewhere (the CPU, torchrun, and what
    :class:`SyncFreePPO` does not cover) it is :class:`SyncFreePPO`.

    The first update runs eagerly (it creates the optimizer state and the gradients); the second records the
    graph (a checkpoint load makes the next update record anew). The graph reads the rollout from static copies
    of the storage (refreshed every update) and the observation normalizers' ``_std`` buffers, which rsl-rl
    replaces by new tensors on every normalizer update: their values are copied back into the recorded tensors
    after each update. Unlike rsl-rl's update, the
    recorded step does not draw the (unused) action sample, so runs with one seed take another random stream from
    the second update on than sync_free's and rsl-rl's (same statistics, not the same numbers).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._graph = None
        self._eager_updates = 0

    def graphable(self) -> bool:
        """Whether updates are replayed from a CUDA graph here (else they run as :class:`SyncFreePPO`'s)."""
        return (
            torch.device(self.device).type == "cuda"
            and self._covered()
            and not self.use_mixed_precision
            and not self.is_multi_gpu  # the gradient all-reduce is not recorded
        )

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """Loading replaces the optimizer's state tensors, which a recorded step would go on writing: record anew."""
        self._graph, self._eager_updates = None, 0
        return super().load(loaded_dict, load_cfg, strict)

    def update(self) -> dict[str, float]:
        if not self.graphable():
            return super().update()
        if self._graph is None and self._eager_updates == 0:
            self._eager_updates += 1
            return super().update()
        with torch.cuda.device(self.device):  # torch.cuda.graph records on the current device's streams
            return self._graph_update()

    def _graph_update(self) -> dict[str, float]:
        src = self._flat_storage()
        if self._graph is None:
            self._capture(src)
        else:
            self._refresh(src)
        mbs = self._idx.numel()
        indices = torch.randperm(self.num_mini_batches * mbs, requires_grad=False, device=self.device)
        self._lr.fill_(self.learning_rate)
        self._lr32.fill_(self.learning_rate)
        self._sums.zero_()
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                self._idx.copy_(indices[i * mbs : (i + 1) * mbs])
                self._graph.replay()
        self.learning_rate = float(self._lr)
        for g in self.optimizer.param_groups:  # what a checkpoint stores (the recorded step reads self._lr32)
            g["lr"] = self.learning_rate
        with torch.no_grad():  # the distribution the runner logs (action std): from the last mini-batch, as rsl-rl's
            actor = self._raw_actor
            actor.distribution.update(actor.mlp(actor.get_latent(self._static["obs"][self._idx])))
        out = self._finish(self._sums)
        self._restore_normalizer_buffers()
        return out

    # ------------------------------------------------------------------ the recorded step
    def _refresh(self, src: dict) -> None:
        s = self._static
        for k in s["obs"].keys():
            s["obs"][k].copy_(src["obs"][k])
        for k in ("actions", "values", "returns", "log_prob", "advantages"):
            s[k].copy_(src[k])
        for a, b in zip(s["params"], src["params"]):
            a.copy_(b)

    def _normalizers(self):
        return [
            m.obs_normalizer
            for m in (self._raw_actor, self._raw_critic)
            if hasattr(getattr(m, "obs_normalizer", None), "_std")
        ]

    def _restore_normalizer_buffers(self) -> None:
        for norm, std in zip(self._normalizers(), self._norm_std):
            if norm._std is not std:
                std.copy_(norm._std)
                norm._std = std

    def _step(self) -> None:
        """One mini-batch of the update on the static buffers (recorded; no host reads, no RNG)."""
        s, idx = self._static, self._idx
        actor, critic = self._raw_actor, self._raw_critic
        obs = s["obs"][idx]
        adv = s["advantages"][idx]
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        actor.distribution.update(actor.mlp(actor.get_latent(obs)))
        log_prob = actor.get_output_log_prob(s["actions"][idx])
        values = critic(obs)
        params = actor.output_distribution_params
        entropy = actor.output_entropy
        if self.desired_kl is not None and self.schedule == "adaptive":
            with torch.no_grad():
                kl = actor.get_kl_divergence(tuple(p[idx] for p in s["params"]), params)
                self._schedule(self._mean_kl(kl), self._lr, self._lr32)
        loss, stats = self._losses(
            log_prob, s["log_prob"][idx], adv, values, s["values"][idx], s["returns"][idx], entropy, params[0]
        )
        self._step_optimizer(loss, actor, critic, set_to_none=False)  # the recorded gradients stay in place
        self._sums += stats

    def _capture(self, src: dict) -> None:
        """Static buffers, a warm-up of the step on a side stream (its effect on weights and optimizer undone),
        then the recording."""
        self._static = {
            "obs": src["obs"].clone(),
            "params": tuple(p.clone() for p in src["params"]),
            **{k: src[k].clone() for k in ("actions", "values", "returns", "log_prob", "advantages")},
        }
        self._idx = torch.arange(self._mini_batch_size(), device=self.device)
        self._lr = torch.tensor(self.learning_rate, dtype=torch.float64, device=self.device)
        self._lr32 = self._lr.float()
        self._sums = torch.zeros(4, dtype=torch.float32, device=self.device)
        self._norm_std = [n._std for n in self._normalizers()]
        opt = self.optimizer
        for g in opt.param_groups:
            g["lr"], g["capturable"] = self._lr32, True
        params = [p for g in opt.param_groups for p in g["params"] if p.requires_grad]
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        keep_p = [p.detach().clone() for p in params]
        keep_s = {p: {k: v.clone() for k, v in opt.state[p].items()} for p in params if p in opt.state}
        side = torch.cuda.Stream(device=self.device)
        side.wait_stream(torch.cuda.current_stream(self.device))
        # the parameters' AccumulateGrad nodes date from the eager first update on the default stream; the
        # warm-up on the side stream is ordered after it (wait_stream), so torch's one-time warning about the
        # mismatch is noise here: off for the warm-up and the recording
        warn = getattr(torch.autograd.graph, "set_warn_on_accumulate_grad_stream_mismatch", lambda on: None)
        warn(False)
        try:
            with torch.cuda.stream(side):
                for _ in range(2):
                    self._step()
            torch.cuda.current_stream(self.device).wait_stream(side)
            with torch.no_grad():  # undo the warm-up
                for p, k in zip(params, keep_p):
                    p.copy_(k)
                for p, st in keep_s.items():
                    for k, v in st.items():
                        opt.state[p][k].copy_(v)
            self._graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self._graph):
                self._step()
        finally:
            warn(True)
        for g in opt.param_groups:  # checkpoints keep a float; the recorded step reads self._lr
            g["lr"] = self.learning_rate

    def save(self) -> dict:
        """rsl-rl's save with the optimizer state as a plain (non-capturable) Adam's, so that any update loads it."""
        out = super().save()
        sd = out["optimizer_state_dict"]
        for g in sd["param_groups"]:
            g["capturable"] = False
            if isinstance(g["lr"], torch.Tensor):
                g["lr"] = float(g["lr"])
        return out
