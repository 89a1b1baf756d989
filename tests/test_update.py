"""The loss assembly in each script's main, against an independently written float64 update on the same batch:
value target A + V_old, coefficients and signs, advantage normalisation (batch or minibatch scope) and --adv-clip,
CleanRL's clipped value loss, gradient-norm clipping, the optimizer step, the learning-rate schedule. The CAPO = PPO
test cannot catch a mistake shared by both; this one recomputes everything the scripts do after the rollout."""

import copy
import dataclasses

import pytest
import torch
from conftest import read_scalars, script

ENV = {"discrete": "CartPole-v1", "continuous": "Pendulum-v1"}
SMALL = dict(num_envs=2, num_steps=16, total_timesteps=32)


def capture(name, tmp_path, monkeypatch, **overrides):
    """One iteration of main, recording the initial agent, the batch, the minibatch permutations, each step's
    gradients (after clipping) and the final agent."""
    m = script(name)
    rec = dict(perms=[], grads=[])
    agent_classes = [n for n in ("Agent", "DiscreteAgent", "ContinuousAgent") if hasattr(m, n)]
    for cls_name in agent_classes:
        base = getattr(m, cls_name)

        def init(self, *a, _base=base):
            _base.__init__(self, *a)
            with torch.no_grad():  # away from the uniform initial policy, where the entropy gradient vanishes
                for p in self.parameters():
                    p.add_(0.5 * torch.randn_like(p))
            rec["initial"] = copy.deepcopy(self)

        monkeypatch.setattr(m, cls_name, type(cls_name, (base,), {"__init__": init}))
    collect = m.collect

    def recording_collect(self, agent):
        batch, episodes = collect(self, agent)
        rec["batch"] = {k: v.clone() for k, v in batch.items()}
        return batch, episodes

    monkeypatch.setattr(m, "collect", recording_collect)
    randperm = torch.randperm

    def recording_randperm(*a, **k):
        rec["perms"].append(randperm(*a, **k))
        return rec["perms"][-1]

    monkeypatch.setattr(torch, "randperm", recording_randperm)
    for opt_name in ("Adam", "RMSprop"):
        base = getattr(torch.optim, opt_name)

        def step(self, *a, _base=base, **k):
            rec["grads"].append([p.grad.clone() for g in self.param_groups for p in g["params"]])
            return _base.step(self, *a, **k)

        monkeypatch.setattr(torch.optim, opt_name, type(opt_name, (base,), {"step": step}))
    kind = "continuous" if name.endswith("continuous") or overrides.pop("continuous", False) else "discrete"
    args = dataclasses.replace(
        m.Args(env_id=ENV[kind], run_dir=str(tmp_path), run_name="run"), **{**SMALL, **overrides}
    )
    [rec["final"]], rec["args"] = m.main(args), args
    return rec


def reference_advantages(b, args, capo):
    """GAE (or CAPO's fused GAE) and, for CAPO, eps_t, written as plain loops in float64."""
    r, v, nv, term, ends = (b[k].double() for k in ("rewards", "values", "next_values", "terminated", "episode_ends"))
    T, N = r.shape
    delta = r + args.gamma * (1 - term) * nv - v

    def gae(lam):
        adv = torch.zeros(T, N, dtype=torch.float64)
        for j in range(N):
            last = 0.0
            for t in reversed(range(T)):
                last = adv[t, j] = delta[t, j] + args.gamma * lam * (1 - ends[t, j]) * last
        return adv

    if not capo:
        return gae(args.gae_lambda), None
    omega = torch.zeros(T, N, dtype=torch.float64)
    for j in range(N):
        for t in range(T):
            window = []
            for k in range(t, min(t + args.window, T)):
                window.append(delta[k, j])
                if ends[k, j]:
                    break
            s, a = sum(window), sum(abs(x) for x in window)
            omega[t, j] = min(max(abs(s) / (a + 1e-8), 0.0), 1.0)
    return omega * gae(args.lambda_l) + (1 - omega) * gae(args.lambda_s), args.eps_min + omega * (
        args.eps_max - args.eps_min
    )


def normalise(a, clip):
    a = (a - a.mean()) / (a.std() + 1e-8)
    return a if clip is None else a.clamp(-clip, clip)


def reference_update(rec, capo=False, a2c=False):
    """Returns (clipped gradients of each optimizer step, gradient norms before clipping, final parameters)."""
    args, b = rec["args"], rec["batch"]
    agent = copy.deepcopy(rec["initial"]).double()
    params = list(agent.parameters())
    adv, eps = reference_advantages(b, args, capo)
    returns = (adv + b["values"].double()).reshape(-1)  # the critic's target: A + V_old
    adv, old_v, old_logp = adv.reshape(-1), b["values"].double().reshape(-1), b["logprobs"].double().reshape(-1)
    eps = eps.reshape(-1) if eps is not None else torch.full_like(adv, getattr(args, "clip_coef", 0.0))
    n = adv.numel()
    obs, actions = b["obs"].double().reshape(n, -1), b["actions"].reshape(n, *b["actions"].shape[2:]).double()
    scope = getattr(args, "norm_adv_scope", "batch")
    if args.norm_adv and scope == "batch":
        adv = normalise(adv, getattr(args, "adv_clip", None))
    minibatches = (
        [torch.arange(n)]
        if a2c
        else [
            p[i : i + n // args.num_minibatches] for p in rec["perms"] for i in range(0, n, n // args.num_minibatches)
        ]
    )
    grads, norms = [], []
    state = [dict(m=torch.zeros_like(p), v=torch.zeros_like(p)) for p in params]
    for k, mb in enumerate(minibatches, 1):
        logp, entropy, value = agent.evaluate(obs[mb], actions[mb])
        a = adv[mb]
        if args.norm_adv and scope == "minibatch":
            a = normalise(a, args.adv_clip)
        if a2c:
            pg = -(a * logp).mean()
        else:
            ratio = torch.exp(logp - old_logp[mb])
            pg = -torch.min(ratio * a, torch.clamp(ratio, 1 - eps[mb], 1 + eps[mb]) * a).mean()
        vl = (value - returns[mb]) ** 2
        if getattr(args, "clip_vloss", False):
            clipped = (old_v[mb] + torch.clamp(value - old_v[mb], -args.clip_coef, args.clip_coef) - returns[mb]) ** 2
            rec["clipped_value_terms"] = rec.get("clipped_value_terms", 0) + int((clipped > vl).sum())
            vl = torch.max(vl, clipped)
        loss = pg + args.vf_coef * vl.mean() - args.ent_coef * entropy.mean()
        g = torch.autograd.grad(loss, params)
        norm = torch.sqrt(sum((x**2).sum() for x in g))
        g = [x * min(1.0, args.max_grad_norm / (norm.item() + 1e-6)) for x in g]
        grads.append(g), norms.append(norm.item())
        with torch.no_grad():  # Adam (eps 1e-5) or RMSprop, written out; lr of the first iteration is the full one
            for p, x, s in zip(params, g, state):
                if a2c:
                    s["v"] = args.rms_prop_alpha * s["v"] + (1 - args.rms_prop_alpha) * x * x
                    p -= args.learning_rate * x / (s["v"].sqrt() + args.rms_prop_eps)
                else:
                    s["m"], s["v"] = 0.9 * s["m"] + 0.1 * x, 0.999 * s["v"] + 0.001 * x * x
                    p -= args.learning_rate * (s["m"] / (1 - 0.9**k)) / ((s["v"] / (1 - 0.999**k)).sqrt() + 1e-5)
    return grads, norms, params


CASES = [  # (script, overrides): coefficients chosen apart so that a swapped or mis-signed one shows
    ("ppo_discrete", dict(ent_coef=0.3, vf_coef=0.7, max_grad_norm=0.05)),
    (
        "ppo_discrete",
        dict(
            clip_vloss=True,
            norm_adv_scope="minibatch",
            adv_clip=0.5,
            max_grad_norm=1e3,
            update_epochs=2,
            learning_rate=0.02,
        ),
    ),
    ("ppo_continuous", dict(ent_coef=0.2, vf_coef=0.3, max_grad_norm=0.1, adv_clip=1.0)),
    ("capo_discrete", dict(ent_coef=0.3, vf_coef=0.7, max_grad_norm=0.05, update_epochs=2)),
    (
        "capo_continuous",
        dict(clip_vloss=True, norm_adv_scope="minibatch", max_grad_norm=1e3, update_epochs=2, learning_rate=0.02),
    ),
    (
        "capo_discrete",
        dict(
            truncation="terminal",
            clip_vloss=True,
            vf_coef=0.25,
            norm_adv_scope="minibatch",
            update_epochs=3,
            learning_rate=0.02,
        ),
    ),
    ("a2c", dict(ent_coef=0.3, vf_coef=0.7, max_grad_norm=0.05, num_steps=5, total_timesteps=10)),
    ("a2c", dict(continuous=True, norm_adv=True, ent_coef=0.2, max_grad_norm=1e3, num_steps=5, total_timesteps=10)),
]


@pytest.mark.parametrize("name,overrides", CASES)
def test_one_update_equals_the_float64_reference(name, overrides, tmp_path, monkeypatch):
    overrides = dict(overrides)
    if name != "a2c":
        overrides.setdefault("num_minibatches", 2)
    rec = capture(name, tmp_path, monkeypatch, **overrides)
    grads, norms, params = reference_update(rec, capo=name.startswith("capo"), a2c=name == "a2c")
    assert len(rec["grads"]) == len(grads) >= 1
    for step, (got, want) in enumerate(zip(rec["grads"], grads)):
        for g, w in zip(got, want):
            torch.testing.assert_close(g.double(), w, rtol=2e-3, atol=2e-6, msg=f"gradient of step {step}")
    for p, w in zip(rec["final"].parameters(), params):
        torch.testing.assert_close(p.detach().double(), w.detach(), rtol=0, atol=0.01 * rec["args"].learning_rate)
    logged = read_scalars(tmp_path / "run")["losses/grad_norm"]
    assert logged[0][1] == pytest.approx(sum(norms) / len(norms), rel=1e-4)  # the mean pre-clip norm of the iteration
    if getattr(rec["args"], "clip_vloss", False):
        assert rec.get("clipped_value_terms", 0) > 0  # the clipped branch was taken somewhere
    clipped = [n > rec["args"].max_grad_norm for n in norms]
    assert all(clipped) if rec["args"].max_grad_norm < 1 else not any(clipped)  # each case exercises what it claims


@pytest.mark.parametrize("name", ["ppo_discrete", "capo_continuous", "a2c"])
def test_learning_rate_schedule(name, tmp_path):
    m = script(name)
    args = m.Args(
        env_id=ENV["continuous" if name.endswith("continuous") else "discrete"],
        run_dir=str(tmp_path),
        run_name="r",
        **dict(SMALL, total_timesteps=128),
        anneal_lr=True,
        learning_rate=1e-3,
    )
    if name != "a2c":
        args = dataclasses.replace(args, num_minibatches=2)
    m.main(args)
    lrs = [v for _, v in read_scalars(tmp_path / "r")["charts/learning_rate"]]
    assert lrs == pytest.approx([1e-3, 0.75e-3, 0.5e-3, 0.25e-3])  # (1 - (i - 1) / 4) x lr
