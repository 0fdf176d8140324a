#!/usr/bin/env python3
"""The network operations of `rtexpo bench nets` (cli/src/bench.rs) in PyTorch, eager mode on the
CPU, for a reference column beside burn's. Same shapes, same medians (of --iters runs after 3
warm-ups). Writes JSON to stdout or --out FILE; progress goes to stderr.

Run in the environment of scripts/torchenv.sh (`make bench-torch`).

- critic_step: the REDQ-10 critic of shared/nets/src/critic.rs, one Adam step at batch 64, as 10
  separate modules and as one batched module (stacked weights, bmm); both reported.
- sample32 / sample1: prefix-conditioned sampling with the flow model of shared/nets/src/flow.rs
  (ball-balancing sizes), 10 Euler steps, under torch.inference_mode().
- bc_step: one step of shared/nets/src/bc.rs's prefix-conditioned flow BC loss, AdamW.
- sgemm: one [512, 256] x [256, 512] torch.mm, for the machine's single-thread matmul speed.
"""

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
import warnings

# The PyPI wheel warns at import that NumPy is absent; nothing here uses NumPy.
warnings.filterwarnings("ignore", message="Failed to initialize NumPy")

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

WARMUP = 3

# Ball-balancing sizes (cli/src/bench.rs: FlowConfig::new(18, 7, 16), prefix d = 5).
OBS, ACTION, HORIZON, PREFIX = 18, 7, 16, 5
CHANNELS, CHANNEL_HIDDEN, TOKEN_HIDDEN, BLOCKS = 256, 512, 64, 4
FLOW_STEPS = 10
# flow.rs LAYER_NORM_EPS (the parameter-free LayerNorm of the mixer).
FLOW_LN_EPS = 1e-6
# Critic (critic.rs CriticConfig::new(120)); burn's LayerNorm default epsilon.
CRITIC_IN, CRITIC_HIDDEN, ENSEMBLE, CRITIC_LN_EPS = 120, (256, 256, 256), 10, 1e-5
BATCH = 64
LR = 3e-4
# burn's Adam / AdamW defaults: betas (0.9, 0.999), epsilon 1e-5.
BETAS, ADAM_EPS = (0.9, 0.999), 1e-5
BC_WEIGHT_DECAY, BC_GRAD_CLIP = 1e-2, 10.0


def median_ms(iters, f):
    """Median wall time of f() in milliseconds over `iters` runs after WARMUP runs."""
    for _ in range(WARMUP):
        f()
    times = []
    for _ in range(max(iters, 1)):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Critic ensemble


class Critic(nn.Module):
    """One Q network: (Linear -> LayerNorm -> ReLU) x 3 -> Linear(1)."""

    def __init__(self, inputs, hidden):
        super().__init__()
        layers, width = [], inputs
        for h in hidden:
            layers += [nn.Linear(width, h), nn.LayerNorm(h, eps=CRITIC_LN_EPS), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x).squeeze(-1)


class SeparateEnsemble(nn.Module):
    """The ensemble as burn has it: E independent modules, Q stacked to [E, B]."""

    def __init__(self, inputs, hidden, members):
        super().__init__()
        self.members = nn.ModuleList(Critic(inputs, hidden) for _ in range(members))

    def forward(self, x):
        return torch.stack([m(x) for m in self.members])


class BatchedEnsemble(nn.Module):
    """The same E MLPs with stacked weights [E, in, out]: one bmm per layer for all members."""

    def __init__(self, separate: SeparateEnsemble):
        super().__init__()
        members = separate.members
        linears = [[l for l in m.net if isinstance(l, nn.Linear)] for m in members]
        norms = [[l for l in m.net if isinstance(l, nn.LayerNorm)] for m in members]
        depth = len(linears[0])

        def stack(ts):
            return nn.Parameter(torch.stack([t.detach().clone() for t in ts]))

        # weights [E, in, out] (transposed nn.Linear weights), biases [E, 1, out]
        self.w = nn.ParameterList(stack([ls[i].weight.t() for ls in linears]) for i in range(depth))
        self.b = nn.ParameterList(
            stack([ls[i].bias.unsqueeze(0) for ls in linears]) for i in range(depth)
        )
        self.gamma = nn.ParameterList(
            stack([ns[i].weight.unsqueeze(0) for ns in norms]) for i in range(depth - 1)
        )
        self.beta = nn.ParameterList(
            stack([ns[i].bias.unsqueeze(0) for ns in norms]) for i in range(depth - 1)
        )
        self.members = len(members)

    def forward(self, x):
        h = x.unsqueeze(0).expand(self.members, *x.shape)  # [E, B, in]
        for i in range(len(self.gamma)):
            h = torch.baddbmm(self.b[i], h, self.w[i])
            h = F.layer_norm(h, (h.shape[-1],), eps=CRITIC_LN_EPS)
            h = torch.relu(torch.addcmul(self.beta[i], h, self.gamma[i]))
        return torch.baddbmm(self.b[-1], h, self.w[-1]).squeeze(-1)  # [E, B]


def critic_loss(q, y):
    """Sum over members of the batch mean of (Q_j - y)^2."""
    return (q - y).square().mean(dim=1).sum()


def bench_critic(iters, gen):
    x = torch.rand(BATCH, CRITIC_IN, generator=gen) * 2 - 1
    y = torch.rand(BATCH, generator=gen) * 2 - 1
    separate = SeparateEnsemble(CRITIC_IN, CRITIC_HIDDEN, ENSEMBLE)
    batched = BatchedEnsemble(separate)
    with torch.no_grad():
        diff = (separate(x) - batched(x)).abs().max().item()
    assert diff < 1e-4, f"batched critic differs from the separate one by {diff}"
    out = {}
    for name, model in (("separate", separate), ("batched", batched)):
        opt = torch.optim.Adam(model.parameters(), lr=LR, betas=BETAS, eps=ADAM_EPS, fused=True)

        def step():
            opt.zero_grad(set_to_none=True)
            loss = critic_loss(model(x), y)
            loss.backward()
            opt.step()

        out[name] = median_ms(iters, step)
        log(f"critic_step ({name}): {out[name]:.2f} ms")
    params = sum(p.numel() for p in separate.parameters())
    return out, params


# --------------------------------------------------------------------------------------------
# Flow model (shared/nets/src/flow.rs)


def time_frequencies(dim):
    """flow.rs time_frequencies: dim/2 angular frequencies, periods 4e-3 .. 4 (in f32)."""
    half = dim // 2
    i = torch.arange(half, dtype=torch.float32)
    fraction = i / (half - 1) if half > 1 else torch.zeros(half)
    min_period, max_period = torch.tensor(4e-3), torch.tensor(4.0)
    period = min_period * torch.pow(max_period / min_period, fraction)
    return 2.0 * math.pi / period


def zero_linear(i, o):
    layer = nn.Linear(i, o)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class MixerBlock(nn.Module):
    def __init__(self, c, h, hidden, token_hidden):
        super().__init__()
        self.token_in = nn.Linear(h, token_hidden)
        self.token_out = nn.Linear(token_hidden, h)
        self.channel_in = nn.Linear(c, hidden)
        self.channel_out = nn.Linear(hidden, c)
        self.adaln_token = zero_linear(c, 3 * c)
        self.adaln_channel = zero_linear(c, 3 * c)

    def forward(self, x, mod_token, mod_channel):
        """x: [B, H, C]; mod_*: [B or 1, H, 3C] = (1 + scale, shift, gate) per token."""
        c = x.shape[-1]
        scale1, shift1, gate1 = mod_token.split(c, dim=-1)
        scale2, shift2, gate2 = mod_channel.split(c, dim=-1)
        # Token mixing: the MLP across the H tokens of every channel. Multiplying each example's
        # [H, C] from the left by the [T, H] weight is the transpose -> Linear -> transpose of
        # flow.rs without the transposes; baddbmm over the broadcast weight keeps every tensor
        # contiguous (torch.matmul(W, y) measured 4x slower: it folds through transposed copies).
        b = x.shape[0]
        y = torch.addcmul(shift1, F.layer_norm(x, (c,), eps=FLOW_LN_EPS), scale1)
        w1, w2 = self.token_in.weight, self.token_out.weight
        t = torch.baddbmm(self.token_in.bias.unsqueeze(-1).expand(b, w1.shape[0], c),
                          w1.expand(b, *w1.shape), y)  # [B, T, C]
        y = torch.baddbmm(self.token_out.bias.unsqueeze(-1).expand(b, w2.shape[0], c),
                          w2.expand(b, *w2.shape), F.gelu(t))  # [B, H, C]
        x = torch.addcmul(x, gate1, y)
        # Channel mixing: the MLP across the C channels of every token.
        y = torch.addcmul(shift2, F.layer_norm(x, (c,), eps=FLOW_LN_EPS), scale2)
        y = self.channel_out(F.gelu(self.channel_in(y)))
        return torch.addcmul(x, gate2, y)


class FlowModel(nn.Module):
    def __init__(self, obs, action, horizon, c=CHANNELS, hidden=CHANNEL_HIDDEN,
                 token_hidden=TOKEN_HIDDEN, blocks=BLOCKS):
        super().__init__()
        self.c = c
        self.action_proj = nn.Linear(action, c)
        self.obs_proj = nn.Linear(obs, c, bias=False)
        self.time_in = nn.Linear(c, c)
        self.time_out = nn.Linear(c, c)
        self.blocks = nn.ModuleList(
            MixerBlock(c, horizon, hidden, token_hidden) for _ in range(blocks)
        )
        self.final_adaln = zero_linear(c, 2 * c)
        self.out_proj = nn.Linear(c, action)
        self.register_buffer("freqs", time_frequencies(c), persistent=False)
        # Added to adaLN outputs so their scale part reads (1 + scale): blending by the prefix
        # mask is affine, so adding before the blend equals adding after it.
        one3 = torch.zeros(3 * c)
        one3[:c] = 1.0
        one2 = torch.zeros(2 * c)
        one2[:c] = 1.0
        self.register_buffer("one3", one3, persistent=False)
        self.register_buffer("one2", one2, persistent=False)

    def encode_obs(self, obs):
        """[R, O] -> [R, 1, C]: once per observation."""
        return self.obs_proj(obs).unsqueeze(1)

    def time_mlp(self, t):
        """[N] flow times -> [N, 1, C]."""
        arg = t.unsqueeze(1) * self.freqs
        emb = torch.cat([arg.sin(), arg.cos()], dim=1)
        return F.silu(self.time_out(F.silu(self.time_in(emb)))).unsqueeze(1)

    def modulations(self, t):
        """Every adaLN layer's output at flow times t [N]: [N, 1, 3C] per block branch and the
        final [N, 1, 2C], with 1 added to the scale parts."""
        emb = self.time_mlp(t)
        mods = []
        for blk in self.blocks:
            mods.append(blk.adaln_token(emb) + self.one3)
            mods.append(blk.adaln_channel(emb) + self.one3)
        mods.append(self.final_adaln(emb) + self.one2)
        return mods

    def velocity(self, obs_emb, x, post, pre, mask):
        """v: [B, H, A] from obs_emb [B or 1, 1, C], x [B, H, A], the modulations of the
        postfix time (`post`, [B or 1, 1, .]) and of tau = 1 (`pre`, [1, 1, .]), and the
        prefix mask [B or 1, H, 1]: each token gets post + mask (pre - post) (flow.rs TimeCond)."""
        mods = [torch.lerp(po, pr, mask) for po, pr in zip(post, pre)]
        h = self.action_proj(x) + obs_emb
        for i, blk in enumerate(self.blocks):
            h = blk(h, mods[2 * i], mods[2 * i + 1])
        scale, shift = mods[-1].split(self.c, dim=-1)
        y = torch.addcmul(shift, F.layer_norm(h, (self.c,), eps=FLOW_LN_EPS), scale)
        return self.out_proj(y)

    def forward(self, obs_emb, x, tau, mask):
        """flow.rs FlowModel::forward: tau [B] (or [1], shared by every example)."""
        pre = self.modulations(torch.ones(1))
        return self.velocity(obs_emb, x, self.modulations(tau), pre, mask)


def reference_forward(model, obs_emb, x, tau, mask):
    """flow.rs FlowModel::forward transcribed literally (transposes, separate +1, explicit
    blend), to check the optimized forward against."""
    c = model.c
    post_emb, pre_emb = model.time_mlp(tau), model.time_mlp(torch.ones(1))

    def mod(layer, parts):
        post, pre = layer(post_emb), layer(pre_emb)
        return (post + mask * (pre - post)).chunk(parts, dim=2)

    def ln(v):
        mean = v.mean(-1, keepdim=True)
        var = (v - mean).square().mean(-1, keepdim=True)
        return (v - mean) / (var + FLOW_LN_EPS).sqrt()

    b, hh, a = x.shape
    h = model.action_proj(x.reshape(b * hh, a)).reshape(b, hh, c) + obs_emb
    for blk in model.blocks:
        s1, sh1, g1 = mod(blk.adaln_token, 3)
        s2, sh2, g2 = mod(blk.adaln_channel, 3)
        y = ln(h) * (s1 + 1) + sh1
        y = y.transpose(1, 2).reshape(b * c, hh)
        y = blk.token_out(F.gelu(blk.token_in(y)))
        h = h + g1 * y.reshape(b, c, hh).transpose(1, 2)
        y = ln(h) * (s2 + 1) + sh2
        y = blk.channel_out(F.gelu(blk.channel_in(y.reshape(b * hh, c))))
        h = h + g2 * y.reshape(b, hh, c)
    scale, shift = mod(model.final_adaln, 2)
    y = ln(h) * (scale + 1) + shift
    return model.out_proj(y.reshape(b * hh, c)).reshape(b, hh, a)


def check_flow(gen):
    """The optimized forward (shared tau, broadcast modulation) against the literal one, with
    non-zero adaLN weights so the modulation matters."""
    model = FlowModel(OBS, ACTION, HORIZON)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "adaln" in name:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.05)
    b = 3
    obs = torch.rand(b, OBS, generator=gen) * 2 - 1
    x = torch.randn(b, HORIZON, ACTION, generator=gen)
    tau = torch.rand(b, generator=gen)
    mask = torch.zeros(b, HORIZON, 1)
    for i, d in enumerate((0, 2, 5)):
        mask[i, :d] = 1.0
    with torch.inference_mode():
        emb = model.encode_obs(obs)
        want = reference_forward(model, emb, x, tau, mask)
        got = model(emb, x, tau, mask)
        err = (want - got).abs().max().item()
        # One shared tau as [1] (how sampling calls it) against tau repeated per example.
        shared = torch.full((b,), 0.3)
        err_shared = (model(emb, x, shared, mask) - model(emb, x, shared[:1], mask)).abs().max().item()
    assert err < 1e-4 and err_shared < 1e-5, f"flow forward mismatch {err} {err_shared}"
    log(f"flow forward matches flow.rs's transcription (max |diff| {err:.1e}, shared tau {err_shared:.1e})")


def sample(model, obs, prefix, n, steps, gen):
    """policy.rs sample (prefix-conditioned, Euler from tau = 0): one observation [1, O], its
    clean prefix [d, A], n candidates. The observation embedding, the prefix mask and the
    tau = 1 modulation are computed once; per step one postfix modulation at [1, 1, .]."""
    d = prefix.shape[0]
    with torch.inference_mode():
        obs_emb = model.encode_obs(obs)  # [1, 1, C], shared by the candidates
        mask = torch.zeros(1, HORIZON, 1)
        mask[:, :d] = 1.0
        pre = model.modulations(torch.ones(1))
        x = torch.randn(n, HORIZON, ACTION, generator=gen)
        dt = 1.0 / steps
        for k in range(steps):
            x[:, :d] = prefix  # prefix held clean before every step
            post = model.modulations(torch.full((1,), k * dt))
            v = model.velocity(obs_emb, x, post, pre, mask)
            x.sub_(v, alpha=dt)
        x[:, :d] = prefix
        return x


def bench_sample(model, iters, gen):
    obs = torch.full((1, OBS), 0.1)
    prefix = torch.full((PREFIX, ACTION), 0.2)
    out = {}
    for n in (32, 1):
        chunk = sample(model, obs, prefix, n, FLOW_STEPS, gen)
        assert chunk.shape == (n, HORIZON, ACTION) and torch.isfinite(chunk).all()
        assert torch.equal(chunk[:, :PREFIX], prefix.expand(n, -1, -1))
        out[n] = median_ms(iters, lambda: sample(model, obs, prefix, n, FLOW_STEPS, gen))
        log(f"sample{n}: {out[n]:.2f} ms")
    # The learner's backup decode: 64 transitions, each its own observation, one candidate.
    many = torch.rand(BATCH, OBS, generator=gen) * 2 - 1
    chunk = sample(model, many, prefix, BATCH, FLOW_STEPS, gen)
    assert chunk.shape == (BATCH, HORIZON, ACTION) and torch.isfinite(chunk).all()
    out["decode64"] = median_ms(iters, lambda: sample(model, many, prefix, BATCH, FLOW_STEPS, gen))
    log(f"decode64: {out['decode64']:.2f} ms")
    return out


# --------------------------------------------------------------------------------------------
# BC step (shared/nets/src/bc.rs)


def clip_per_parameter(params, max_norm):
    """burn's GradientClipping::Norm: each parameter's gradient scaled to norm <= max_norm on its
    own (burn clips per parameter tensor, not by the global norm)."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch._foreach_norm(grads)
    coefs = [torch.clamp(max_norm / (n + 1.1754944e-38), max=1.0) for n in norms]
    torch._foreach_mul_(grads, coefs)


def bench_bc(iters, gen):
    model = FlowModel(OBS, ACTION, HORIZON)
    params = list(model.parameters())
    opt = torch.optim.AdamW(params, lr=LR, betas=BETAS, eps=ADAM_EPS,
                            weight_decay=BC_WEIGHT_DECAY, fused=True)
    b, h, a = BATCH, HORIZON, ACTION
    obs = torch.rand(b, OBS, generator=gen) * 2 - 1
    clean = torch.rand(b, h, a, generator=gen) * 2 - 1
    valid = torch.ones(b, h, 1)
    prefix_len = torch.randint(0, PREFIX + 1, (b,), generator=gen)

    def step():
        tau = torch.rand(b, generator=gen)
        eps = torch.randn(b, h, a, generator=gen)
        prefix = (torch.arange(h).unsqueeze(0) < prefix_len.unsqueeze(1)).float().unsqueeze(-1)
        loss_mask = valid * (1.0 - prefix)
        tau3 = tau.view(b, 1, 1)
        noisy = clean * tau3 + eps * (1.0 - tau3)  # A^tau on the postfix
        x = torch.lerp(noisy, clean, prefix)  # the clean action on the prefix
        v = model(model.encode_obs(obs), x, tau, prefix)
        err = (v - (eps - clean)) * loss_mask
        loss = err.square().sum() / (loss_mask.sum() * a).clamp_min(1.0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        clip_per_parameter(params, BC_GRAD_CLIP)
        opt.step()
        return loss.item()

    assert math.isfinite(step())
    ms = median_ms(iters, step)
    log(f"bc_step: {ms:.2f} ms")
    return ms


# --------------------------------------------------------------------------------------------
# sgemm and FLOP counts


def bench_sgemm(iters, gen, m=512, k=256, n=512):
    a = torch.randn(m, k, generator=gen)
    b = torch.randn(k, n, generator=gen)
    out = torch.empty(m, n)
    reps = 10  # per timed run, above the timer's resolution
    ms = median_ms(iters, lambda: [torch.mm(a, b, out=out) for _ in range(reps)]) / reps
    gflops = 2 * m * n * k / (ms * 1e-3) / 1e9
    log(f"sgemm {m}x{k}x{n}: {ms:.3f} ms, {gflops:.1f} GFLOP/s")
    return {"m": m, "k": k, "n": n, "ms": ms, "gflops": gflops}


def mm(m, k, n):
    return 2 * m * k * n


def flow_flops(n, steps=FLOW_STEPS, h=HORIZON, c=CHANNELS, hidden=CHANNEL_HIDDEN,
               t=TOKEN_HIDDEN, a=ACTION, o=OBS, blocks=BLOCKS):
    """Matmul FLOPs (2 m n k per product) of sampling n candidates of one observation.

    `per_token` scales with the candidates; `conditioning` is the time MLP and the adaLN layers
    for one flow time (one row). The fused sampler runs the conditioning once per step (postfix
    tau) plus once per call (tau = 1, prefix); flow.rs FlowModel::forward with tau [B] runs the
    postfix conditioning on all B rows and the prefix one on one row every step."""
    rows = n * h
    per_token = {
        "action_proj": mm(rows, a, c),
        "token_mlp": blocks * (mm(n * c, h, t) + mm(n * c, t, h)),
        "channel_mlp": blocks * (mm(rows, c, hidden) + mm(rows, hidden, c)),
        "out_proj": mm(rows, c, a),
    }
    conditioning = {
        "time_mlp": 2 * mm(1, c, c),
        "adaln": blocks * 2 * mm(1, c, 3 * c) + mm(1, c, 2 * c),
    }
    step_tokens = sum(per_token.values())
    cond = sum(conditioning.values())
    obs = mm(1, o, c)
    return {
        "candidates": n,
        "steps": steps,
        "per_step_per_token": per_token,
        "per_step_tokens": step_tokens,
        "conditioning_one_time": conditioning,
        "conditioning_one_time_total": cond,
        "obs_proj": obs,
        # the fused / this script's sampler: conditioning once per step + once for tau = 1
        "total": steps * (step_tokens + cond) + cond + obs,
        # FlowModel::forward as sample_with(Forward::Burn) calls it (tau [B], prefix per step)
        "total_burn_forward": steps * (step_tokens + (n + 1) * cond) + obs,
    }


# --------------------------------------------------------------------------------------------


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iters", type=int, default=20, help="timed runs per measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--out", help="write the JSON here instead of stdout")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    log(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
        f"CPU capability {torch.backends.cpu.get_cpu_capability()}")

    check_flow(gen)
    critic, critic_params = bench_critic(args.iters, gen)
    flow = FlowModel(OBS, ACTION, HORIZON)
    flow_params = sum(p.numel() for p in flow.parameters())
    log(f"parameters: flow model {flow_params}, critic ensemble {critic_params} "
        f"({critic_params // ENSEMBLE} per member)")
    samples = bench_sample(flow, args.iters, gen)
    bc = bench_bc(args.iters, gen)
    sgemm = bench_sgemm(args.iters, gen)
    flops32, flops1 = flow_flops(32), flow_flops(1)

    fastest = min(critic, key=critic.get)
    result = {
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "threads": torch.get_num_threads(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl": torch.backends.mkl.is_available(),
        "iters": args.iters,
        "warmup": WARMUP,
        "mode": "eager",
        "ms": {
            "critic_step": critic[fastest],
            "critic_step_separate": critic["separate"],
            "critic_step_batched": critic["batched"],
            "sample32": samples[32],
            "sample1": samples[1],
            "decode64": samples["decode64"],
            "bc_step": bc,
            "sgemm": sgemm["ms"],
        },
        "critic_step_form": fastest,
        "sgemm": sgemm,
        "flops": {"sample32": flops32, "sample1": flops1},
        "achieved_gflops": {
            "sample32": flops32["total"] / (samples[32] * 1e-3) / 1e9,
            "sample1": flops1["total"] / (samples[1] * 1e-3) / 1e9,
        },
        "params": {
            "flow": flow_params,
            "critic_ensemble": critic_params,
            "critic_member": critic_params // ENSEMBLE,
        },
        "settings": {
            "critic": {"members": ENSEMBLE, "input": CRITIC_IN, "hidden": list(CRITIC_HIDDEN),
                       "batch": BATCH, "layer_norm_eps": CRITIC_LN_EPS,
                       "loss": "sum_j mean_b (Q_j - y)^2",
                       "optimizer": f"Adam lr {LR} betas {list(BETAS)} eps {ADAM_EPS} fused"},
            "flow": {"obs": OBS, "action": ACTION, "horizon": HORIZON, "prefix": PREFIX,
                     "channels": CHANNELS, "channel_hidden": CHANNEL_HIDDEN,
                     "token_hidden": TOKEN_HIDDEN, "blocks": BLOCKS, "steps": FLOW_STEPS,
                     "layer_norm_eps": FLOW_LN_EPS},
            "bc": {"batch": BATCH, "prefix_len": f"U{{0..{PREFIX}}}",
                   "optimizer": f"AdamW lr {LR} betas {list(BETAS)} eps {ADAM_EPS} "
                                f"weight_decay {BC_WEIGHT_DECAY} fused",
                   "grad_clip": f"norm {BC_GRAD_CLIP} per parameter tensor (as burn)"},
        },
    }
    text = json.dumps(result, indent=2)
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            f.write(text + "\n")
        log(f"wrote {args.out}")
    else:
        print(text)


if __name__ == "__main__":
    main()
