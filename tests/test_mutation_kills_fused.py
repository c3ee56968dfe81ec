"""Sharper tests of ``objectives/fused.py``, written for the mutation check (docs/results/mutation/).

On small synthetic batches (no env, no collector: cheap enough to run for every mutant), with the
policy, critic and adversary moved since the batch was prepared so that every clip binds on some
rows and not others:

- the fused objective against the loss module it stands in for (``TGPPOLoss``, ``TGACLoss``,
  ``ClipPPOLoss``, ``PPOLoss``; Gaussian and Categorical actors; nominal and adversarial collection, the
  adversary's clip), values, diagnostics and gradients; the batch ESS against its closed form;
- the critic loss with a binding value clip against its per-row closed form
  ``mean(max(d(G, V), d(G, V_old + clamp(V - V_old, -c, c))))`` for every distance: a fused path
  that reduced each distance before the maximum passes the tests where the critic has not moved
  since the batch was collected (the clip is then vacuous);
- the seed dimension (``heads=SeedHeads(...)``) on two seeds' rows against each seed's own call:
  every output ``[S]``, each entry the seed's own means and advantage standardisation;
- :meth:`FusedPPOObjective.minibatch` keeps the per-batch entries and indexes the rest.
"""

from __future__ import annotations

import math
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale
from tensordict.nn import TensorDictModule as Mod
from tensordict.nn import TensorDictSequential as Seq
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.modules.distributions import IndependentNormal
from torchrl.objectives import ClipPPOLoss, PPOLoss, ValueEstimators

from torchrl_tg.modules import ObservationNormalizer, make_transition_adversary
from torchrl_tg.objectives import TGACLoss, TGPPOLoss
from torchrl_tg.objectives.fused import FusedPPOObjective, SeedHeads, UnsupportedByFusedUpdate

OBS, ACT, D, STD, B, T = 5, 3, 2, 0.05, 4, 16


def _perturb(params, scale, seed):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in params:
            p.add_(scale * torch.randn(p.shape, generator=g))


def _case(loss_cls="tg", *, discrete=False, collection="nominal", kind="l2", clip_value=None,
          adversary_clip=None, entropy=True, seed=0):
    """``(loss, fused, flat batch, heads)``: the batch prepared by the loss's own estimator, then
    the policy, critic and adversary moved."""
    torch.manual_seed(seed)
    norm = ObservationNormalizer(OBS)
    norm.update(torch.randn(200, OBS) * 2 + 0.5)
    if discrete:
        pol = nn.Linear(OBS, ACT)
        actor = ProbabilisticActor(Seq(norm, Mod(pol, ["observation_normalized"], ["logits"])),
                                   in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                                   return_log_prob=True)
    else:
        pol = nn.Sequential(nn.Linear(OBS, ACT), AddStateIndependentNormalScale(ACT))
        actor = ProbabilisticActor(Seq(norm, Mod(pol, ["observation_normalized"], ["loc", "scale"])),
                                   in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                                   return_log_prob=True)
    val = nn.Linear(OBS, 1)
    critic = Seq(norm, ValueOperator(val, in_keys=["observation_normalized"]))
    common = dict(entropy_bonus=entropy, entropy_coeff=0.01, critic_coeff=0.7, loss_critic_type=kind,
                  normalize_advantage=True, clip_value=clip_value)
    adversary = None
    if loss_cls in ("clip_ppo", "ppo"):
        loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, **common) if loss_cls == "clip_ppo" else (
            PPOLoss(actor, critic, **common))
        loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.8)
    else:
        adversary = make_transition_adversary(OBS, ACT, D, std=STD, normalizer=norm)
        _perturb(adversary.parameters(), 0.3, seed + 1)
        cls, clip = (TGPPOLoss, dict(clip_epsilon=0.2)) if loss_cls == "tg" else (TGACLoss, {})
        loss = cls(actor, critic, adversary, beta=0.3, collection=collection,
                   adversary_clip_epsilon=adversary_clip, **clip, **common)
        loss.make_value_estimator(gamma=0.9, lmbda=0.8, state_correction=True)
    data = TensorDict(observation=torch.randn(B, T, OBS), batch_size=[B, T])
    with torch.no_grad():
        data = actor(data)
    done = torch.rand(B, T, 1) < 0.1
    data["next"] = TensorDict(
        observation=torch.randn(B, T, OBS), reward=torch.randn(B, T, 1), done=done,
        terminated=done & (torch.rand(B, T, 1) < 0.5), transition_noise=STD * torch.randn(B, T, D),
        batch_size=[B, T],
    )
    if adversary is not None and collection == "adversarial":
        with torch.no_grad():  # the batch's p~: the log-ratio the adversary collected with
            data["next", "transition_noise"] = adversary.sample_noise(data)
    with torch.no_grad():
        loss.value_estimator(data)
    _perturb([*pol.parameters(), *val.parameters()], 0.3, seed + 2)
    if adversary is not None:
        _perturb(adversary.parameters(), 0.1, seed + 3)
    fused = FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val)
    heads = SeedHeads(pol, val, adversary.network if adversary is not None else None)
    return loss, fused, data.reshape(-1), heads


CASES = {
    "tg-nominal-l2": dict(),
    "tg-nominal-l1-clip_value": dict(kind="l1", clip_value=0.1),
    "tg-adversarial-smooth_l1-clips": dict(collection="adversarial", kind="smooth_l1", clip_value=0.1,
                                            adversary_clip=0.1),
    "tg-categorical": dict(discrete=True, clip_value=0.1),
    "tg_ac-unclipped-no_entropy": dict(loss_cls="tg_ac", entropy=False),
    "clip_ppo-l2-clip_value": dict(loss_cls="clip_ppo", clip_value=0.1),
    "ppo-unclipped": dict(loss_cls="ppo"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fused_equals_the_loss_module_on_a_synthetic_batch(case):
    loss, fused, flat, _ = _case(**CASES[case])
    data = fused.gather(flat)
    idx = torch.randperm(flat.numel(), generator=torch.Generator().manual_seed(4))[:40]
    out, ref = fused(data, idx), loss(flat[idx])
    keys = {k for k in ref.keys() if k.startswith("loss_")}
    assert {k for k in out if k.startswith("loss_")} == keys
    diagnostics = ["clip_fraction", "kl_approx", "entropy"]
    if fused.adversary is not None:
        diagnostics += ["ratio_mean", "ratio_max", "kl"]
        # the fused ESS is the whole batch's: the closed form (sum w)^2 / (N sum w^2) in float64
        if loss.collection == "nominal":
            w = flat["log_cumulative_transition_ratio"].double().exp()
            ess = float(w.sum() ** 2 / (w.numel() * (w**2).sum()))
            assert ess < 0.9
        else:
            ess = 1.0
        assert float(out["ess"]) == pytest.approx(ess, rel=1e-6)
    if fused._clip_bounds() is None:  # TG-AC, PPOLoss: the unclipped surrogate
        assert float(out["clip_fraction"]) == 0.0 and out["clip_fraction"].shape == ()
        if "clip_fraction" not in ref.keys():  # (PPOLoss logs none)
            diagnostics.remove("clip_fraction")
    else:
        assert 0 < float(ref["clip_fraction"]) < 1
    if not loss.entropy_bonus:  # the loss then logs no entropy; the fused path's is the same formula
        diagnostics.remove("entropy")
    for k in [*keys, *diagnostics]:
        assert out[k].shape == (), k
        torch.testing.assert_close(out[k], ref[k].to(out[k].dtype), rtol=1e-5, atol=1e-6, msg=k)
    params = [*fused.policy_head.parameters(), *fused.value_head.parameters()]
    if fused.adversary is not None:
        params += list(fused.adversary.parameters())
    total, ref_total = sum(out[k] for k in keys), sum(ref[k] for k in keys)
    for g, r in zip(torch.autograd.grad(total, params, allow_unused=True),
                    torch.autograd.grad(ref_total, params, allow_unused=True)):
        if r is None:
            assert g is None or not g.any()
        else:
            torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6 + 1e-5 * float(r.abs().max()))
    # with_adversary=False: the agent's part alone
    agent = fused(data, idx, with_adversary=False)
    assert "loss_adversary" not in agent
    for k in agent:
        torch.testing.assert_close(agent[k], out[k], rtol=0, atol=0, msg=k)


def _distance(d: float, kind: str) -> float:
    if kind == "l2":
        return d * d
    if kind == "l1":
        return abs(d)
    return 0.5 * d * d if abs(d) < 1 else abs(d) - 0.5  # smooth_l1, beta = 1


@pytest.mark.parametrize("kind", ["l2", "l1", "smooth_l1"])
def test_critic_loss_with_a_binding_value_clip_equals_its_closed_form(kind):
    loss, fused, flat, _ = _case("clip_ppo", kind=kind, clip_value=0.1)
    data = fused.gather(flat)
    idx = torch.arange(flat.numel())
    with torch.no_grad():
        value = fused.value_head(data["observation_normalized"]).double().flatten().tolist()
    old = data["state_value"].double().flatten().tolist()
    target = data["value_target"].double().flatten().tolist()
    clip = sorted(abs(v - o) for v, o in zip(value, old))[len(value) // 2]  # binds on half the rows
    loss.clip_value.fill_(clip)
    rows, clipped_wins = [], 0
    for v, o, g in zip(value, old, target):
        a, b = _distance(g - v, kind), _distance(g - (o + min(max(v - o, -clip), clip)), kind)
        rows.append(max(a, b))
        clipped_wins += b > a
    assert 0 < clipped_wins < len(rows)  # the maximum picks either side on some rows
    expected = 0.7 * math.fsum(rows) / len(rows)
    out = fused(data, idx)["loss_critic"]
    assert out.shape == ()
    assert float(out.detach()) == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("case", [dict(), dict(discrete=True), dict(loss_cls="tg_ac")],
                         ids=["gaussian", "categorical", "unclipped"])
def test_seed_dimension_gives_each_seeds_own_outputs(case):
    """Two seeds' minibatches stacked ``[S, B, ...]`` with the same heads (the seeds differ by their
    rows, the second's advantage scaled and shifted): each output is ``[S]`` (the unclipped
    surrogate's zero clip fraction too) and its entry ``s`` is ``forward(rows_s, None)``, the
    adversary's too."""
    loss, fused, flat, heads = _case(clip_value=0.1, **case)
    data = fused.gather(flat)
    g = torch.Generator().manual_seed(3)
    idxs = [torch.randperm(flat.numel(), generator=g)[:40] for _ in range(2)]
    rows = [fused.minibatch(data, i) for i in idxs]
    for k in fused.per_batch_keys:  # minibatch: the per-batch entries as they are, the rest indexed
        assert rows[0][k] is data[k]
    for k in set(data) - fused.per_batch_keys:
        assert torch.equal(rows[0][k], data[k][idxs[0]]), k
    assert fused(rows[0], None)["loss_objective"] == fused(data, idxs[0])["loss_objective"]
    rows[1] = {**rows[1], "advantage": rows[1]["advantage"] * 3.0 + 1.0}
    stacked = {k: torch.stack([r[k] for r in rows]) for k in data}
    for with_adversary in (False, True):
        out = fused(stacked, None, heads=heads, with_adversary=with_adversary)
        refs = [fused(r, None, with_adversary=with_adversary) for r in rows]
        assert set(out) == set(refs[0])
        for k in refs[0]:
            assert out[k].shape == (2,), k
            for s in range(2):
                torch.testing.assert_close(out[k][s], torch.as_tensor(refs[s][k], dtype=out[k].dtype),
                                           rtol=1e-5, atol=1e-6, msg=f"seed {s}: {k}")
    adv_out = fused.adversary_loss(stacked, None, heads=heads)
    for s in range(2):
        ref = fused.adversary_loss(rows[s], None)
        for k in ref:
            torch.testing.assert_close(adv_out[k][s], torch.as_tensor(ref[k], dtype=adv_out[k].dtype),
                                       rtol=1e-5, atol=1e-6, msg=f"seed {s}: {k}")


@pytest.mark.parametrize("seeds, rows", [(1, 40), (3, 40), (2, 1), (2, 2)],
                         ids=["one seed", "three seeds", "one row per seed", "two rows per seed"])
def test_seed_dimension_edges_give_each_seeds_own_outputs(seeds, rows):
    """One seed (``[1, B, ...]``), three (more seeds than noise dimensions, D = 2: a per-seed
    ``[S, K]`` table that broadcast against ``[S, B, D, K]`` would not fit), one row per seed
    (nothing to standardise: the advantage is used as it is, as a single row's is without seeds,
    not turned into NaN) and two (the smallest minibatch that is standardised), with and without
    seeds, against the loss module."""
    loss, fused, flat, heads = _case(clip_value=0.1)
    data = fused.gather(flat)
    g = torch.Generator().manual_seed(5)
    parts = [fused.minibatch(data, torch.randperm(flat.numel(), generator=g)[:rows]) for _ in range(seeds)]
    stacked = {k: torch.stack([r[k] for r in parts]) for k in data}
    out = fused(stacked, None, heads=heads)
    if rows <= 2:  # without seeds too, as by the loss module
        idx = torch.tensor([7, 30][:rows])
        one, ref = fused(data, idx), loss(flat[idx])
        for k in ("loss_objective", "loss_critic", "loss_adversary"):
            assert torch.isfinite(one[k]), k
            torch.testing.assert_close(one[k], ref[k], rtol=1e-5, atol=1e-6, msg=k)
    for s, part in enumerate(parts):
        ref = fused(part, None)
        for k in ref:
            assert out[k].shape == (seeds,), k
            assert torch.isfinite(out[k]).all(), k
            torch.testing.assert_close(out[k][s], torch.as_tensor(ref[k], dtype=out[k].dtype),
                                       rtol=1e-5, atol=1e-6, msg=f"seed {s}: {k}")


def test_seed_dimension_reads_each_seeds_heads():
    """Seeds with their own parameters (policy, critic and adversary): the seeded call runs the given
    heads, each seed's entry equals the objective on that seed's rows with its parameters loaded."""
    loss, fused, flat, _ = _case(clip_value=0.1)
    data = fused.gather(flat)
    mods = [fused.policy_head, fused.value_head, fused.adversary.network]
    g = torch.Generator().manual_seed(6)
    params = [[{n: p.detach().clone() for n, p in m.named_parameters()} for m in mods]]
    params.append([{n: p + 0.3 * torch.randn(p.shape, generator=g) for n, p in d.items()} for d in params[0]])

    def head(i):
        def call(x):
            outs = [torch.func.functional_call(mods[i], params[s][i], (x[s],)) for s in range(x.shape[0])]
            return tuple(map(torch.stack, zip(*outs))) if isinstance(outs[0], tuple) else torch.stack(outs)
        return call

    idxs = [torch.randperm(flat.numel(), generator=g)[:40] for _ in range(2)]
    rows = [fused.minibatch(data, i) for i in idxs]
    stacked = {k: torch.stack([r[k] for r in rows]) for k in data}
    out = fused(stacked, None, heads=SeedHeads(head(0), head(1), head(2)))
    for s in range(2):
        with torch.no_grad():
            for m, p in zip(mods, params[s]):
                for n, t in m.named_parameters():
                    t.copy_(p[n])
        ref = fused(rows[s], None)
        for k in ref:
            torch.testing.assert_close(out[k][s], torch.as_tensor(ref[k], dtype=out[k].dtype),
                                       rtol=1e-5, atol=1e-6, msg=f"seed {s}: {k}")
    for k in ("loss_objective", "loss_critic", "loss_adversary", "kl", "entropy"):
        assert float((out[k][0] - out[k][1]).abs()) > 1e-4, k  # the seeds' parameters matter


def test_batch_ess_under_adversarial_collection_is_one():
    """Adversarial collection draws the batch from p~ itself: every weight is 1 and the fused ESS is
    exactly 1, whatever cumulative ratio the batch holds (the estimator writes zeros there) and
    when it holds none (as the loss module's fallback); nominal collection reads it."""
    loss, fused, flat, _ = _case(collection="adversarial")
    key = loss.tensor_keys.log_cumulative_ratio
    assert not flat[key].any()  # what the estimator wrote
    flat[key] = torch.randn(flat[key].shape, generator=torch.Generator().manual_seed(8))
    assert float(fused.gather(flat)["ess"]) == 1.0
    without = flat.exclude(key)
    assert float(fused.gather(without)["ess"]) == 1.0
    assert float(loss.loss_adversary(without)["ess"]) == 1.0
    loss.collection = "nominal"
    w = flat[key].double().exp()
    assert float(fused.gather(flat)["ess"]) == pytest.approx(float(w.sum() ** 2 / (w.numel() * (w**2).sum())),
                                                             rel=1e-6)


@pytest.mark.parametrize("mask", [("collector", "mask"), "shifted_valid"])
def test_a_batch_with_a_validity_mask_is_refused(mask):
    """The loss module (``loss_mask_key="auto"``) would weight the rows by the mask; the fused path
    does not implement it, so it refuses the batch by name rather than ignore the mask."""
    loss, fused, flat, _ = _case("clip_ppo")
    flat[mask] = torch.ones(flat.shape, dtype=torch.bool)
    with pytest.raises(UnsupportedByFusedUpdate, match="validity mask") as info:
        fused.gather(flat)
    assert repr(mask) in str(info.value)


def test_clip_values_written_to_the_loss_reach_the_fused_path():
    """``clip_epsilon`` and ``clip_value`` read from the loss at every call: a new tensor (the same
    version number as the cached one) and then an in-place write (the same tensor) both reach it."""
    loss, fused, flat, _ = _case("clip_ppo", clip_value=0.1)
    data = fused.gather(flat)
    idx = torch.arange(flat.numel())

    def check():
        out, ref = fused(data, idx), loss(flat[idx])
        for k in ("loss_objective", "loss_critic", "clip_fraction"):
            torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6, msg=k)
        return {k: float(v.detach()) for k, v in out.items()}

    before = check()
    loss.clip_epsilon = torch.tensor(0.05)
    loss.clip_value = torch.tensor(0.03)
    assert loss.clip_epsilon._version == loss.clip_value._version == 0
    replaced = check()
    loss.clip_epsilon.fill_(0.4)
    loss.clip_value.fill_(0.5)
    in_place = check()
    for k in ("loss_objective", "loss_critic", "clip_fraction"):
        assert before[k] != replaced[k] != in_place[k], k


# --- fourth run: the construction checks (``_validate``) and the clip values' cache


def _parts(*, shared_trunk=False, distribution_kwargs=None):
    """``(norm, pol, val, actor, critic)``: a Gaussian actor and a critic on one normaliser."""
    torch.manual_seed(0)
    norm = ObservationNormalizer(OBS)
    trunk = nn.Linear(OBS, 8)
    if shared_trunk:
        pol = nn.Sequential(trunk, nn.Linear(8, ACT), AddStateIndependentNormalScale(ACT))
        val = nn.Sequential(trunk, nn.Linear(8, 1))
    else:
        pol = nn.Sequential(nn.Linear(OBS, ACT), AddStateIndependentNormalScale(ACT))
        val = nn.Linear(OBS, 1)
    actor = ProbabilisticActor(Seq(norm, Mod(pol, ["observation_normalized"], ["loc", "scale"])),
                               in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               distribution_kwargs=distribution_kwargs, return_log_prob=True)
    critic = Seq(norm, ValueOperator(val, in_keys=["observation_normalized"]))
    return norm, pol, val, actor, critic


def _refusal(option, fix):
    return re.escape(
        f"{option} is not implemented by the fused update (FusedPPOObjective); set "
        f"algo.fused_update=false to train with the loss module itself, or {fix}."
    )


def _set(loss, **attrs):
    for k, v in attrs.items():
        setattr(loss, k, v)
    return loss


def _adversary():
    return make_transition_adversary(OBS, ACT, D, std=STD)


REFUSALS = {
    "reduction": (lambda a, c: ClipPPOLoss(a, c, reduction="sum"),
                  "the loss's reduction='sum'", "build the loss with reduction='mean'"),
    "exclude_dims": (lambda a, c: ClipPPOLoss(a, c, normalize_advantage_exclude_dims=(-1,)),
                     "normalize_advantage_exclude_dims", "leave it empty"),
    "advantage_norm": (lambda a, c: _set(ClipPPOLoss(a, c), advantage_norm=object()),
                       "advantage_norm (a ValueNorm)", "use normalize_advantage"),
    "delay_actor": (lambda a, c: ClipPPOLoss(a, c, delay_actor=True), "delay_actor=True", "leave it False"),
    "max_importance_ratio": (lambda a, c: ClipPPOLoss(a, c, max_importance_ratio=10.0),
                             "max_importance_ratio", "leave it None"),
    "entropy_map": (lambda a, c: _set(ClipPPOLoss(a, c), _entropy_coeff_map={"action": 0.1}),
                    "a per-head entropy_coeff mapping", "use a float algo.entropy_coeff"),
    "mask_key": (lambda a, c: _set(ClipPPOLoss(a, c), loss_mask_key="valid"),
                 "loss_mask_key='valid'", "leave it 'auto'"),
    "no_critic": (lambda a, c: TGACLoss(a, None, _adversary()),
                  "a loss without a critic (critic_network=None)", "give the loss a critic"),
    "asymmetric_clip": (lambda a, c: ClipPPOLoss(a, c, clip_epsilon=(0.2, 0.28)),
                        "an asymmetric clip_epsilon=(low, high)", "use a float algo.clip_epsilon"),
    "critic_type": (lambda a, c: _set(ClipPPOLoss(a, c), loss_critic_type="huber"),
                    "algo.loss_critic_type=huber", "use one of l2, l1, smooth_l1"),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_each_unsupported_option_is_refused_with_its_fix(case):
    """The whole message: the option by name and its own fix."""
    build, option, fix = REFUSALS[case]
    norm, pol, val, actor, critic = _parts()
    loss = build(actor, critic)
    with pytest.raises(UnsupportedByFusedUpdate, match="^" + _refusal(option, fix) + "$"):
        FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val)


def test_refusals_of_the_actor_the_heads_and_the_adversary():
    """An actor with distribution kwargs, heads that share parameters under ``separate_losses``, and
    an adversary that lacks the fused path's methods are refused by name; with separate heads
    ``separate_losses=True`` is accepted, and so is a loss without an adversary."""
    norm, pol, val, actor, critic = _parts(distribution_kwargs={"upscale": 3.0})
    with pytest.raises(UnsupportedByFusedUpdate, match=r"^distribution_kwargs=\{'upscale': 3.0\} on the actor"):
        FusedPPOObjective.from_loss(ClipPPOLoss(actor, critic), normalizer=norm, policy_head=pol, value_head=val)
    norm, pol, val, actor, critic = _parts(shared_trunk=True)
    assert not FusedPPOObjective.from_loss(ClipPPOLoss(actor, critic), normalizer=norm, policy_head=pol,
                                           value_head=val).discrete
    with pytest.raises(UnsupportedByFusedUpdate, match="^" + _refusal(
            "separate_losses=True with parameters shared by the policy and value heads", "use separate heads")):
        FusedPPOObjective.from_loss(ClipPPOLoss(actor, critic, separate_losses=True), normalizer=norm,
                                    policy_head=pol, value_head=val)
    norm, pol, val, actor, critic = _parts()
    fused = FusedPPOObjective.from_loss(ClipPPOLoss(actor, critic, separate_losses=True), normalizer=norm,
                                        policy_head=pol, value_head=val)
    assert fused.adversary is None and not fused.discrete
    loss = TGPPOLoss(actor, critic, _adversary(), beta=0.3)
    assert FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val).adversary is (
        loss.adversary_network)
    loss.adversary_network = nn.Linear(2, 2)
    names = ("network_input, logits_from_input, cell_log_probs, cell_decomposition, "
             "log_ratio_from_cell_log_probs, kl_from_cell_log_probs, nominal_cell_log_probs")
    with pytest.raises(UnsupportedByFusedUpdate, match="^" + _refusal(
            f"an adversary of type Linear (it lacks {names})", "use a torchrl_tg.modules.TransitionAdversary")):
        FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val)


def test_heads_and_normaliser_must_be_the_losses_own():
    """A head without parameters and a normaliser outside the actor are refused by name."""
    norm, pol, val, actor, critic = _parts()
    loss = ClipPPOLoss(actor, critic)
    with pytest.raises(ValueError, match=r"^the actor head given to FusedPPOObjective is not the loss's actor"):
        FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=nn.Identity(), value_head=val)
    with pytest.raises(ValueError, match=r"^the critic head given to FusedPPOObjective is not the loss's critic"):
        FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=nn.Identity())
    with pytest.raises(ValueError, match=r"^normalizer is not the observation normaliser inside"):
        FusedPPOObjective.from_loss(loss, normalizer=ObservationNormalizer(OBS), policy_head=pol, value_head=val)


@pytest.mark.parametrize("name", ["normalize_advantage_exclude_dims", "advantage_norm", "delay_actor",
                                  "max_importance_ratio", "_entropy_coeff_map"])
def test_a_loss_without_an_optional_attribute_is_accepted(name):
    """A TorchRL version whose loss has no such attribute (an option it does not have) is read as
    the option unset, not refused (``getattr``'s defaults)."""
    norm, pol, val, actor, critic = _parts()
    loss = ClipPPOLoss(actor, critic)
    delattr(loss, name)
    assert not hasattr(loss, name)
    assert not FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val).discrete


def test_clip_values_are_computed_once_per_buffer_version():
    """``_cached``: ``fn`` runs once while the loss's buffer stays the same tensor at the same
    version, and again after an in-place write or a new tensor."""
    loss, fused, _, _ = _case("clip_ppo", clip_value=0.1)
    calls = []

    def fn(v):
        calls.append(v)
        return (v, -v)

    first = fused._cached("clip_epsilon", fn)
    assert first == (pytest.approx(0.2), pytest.approx(-0.2)) and len(calls) == 1
    assert fused._cached("clip_epsilon", fn) is first and len(calls) == 1
    loss.clip_epsilon.fill_(0.3)
    assert fused._cached("clip_epsilon", fn)[0] == pytest.approx(0.3) and len(calls) == 2
    assert fused._cached("clip_epsilon", fn)[0] == pytest.approx(0.3) and len(calls) == 2
    loss.clip_epsilon = torch.tensor(0.1)
    assert fused._cached("clip_epsilon", fn)[0] == pytest.approx(0.1) and len(calls) == 3


def test_an_actor_without_a_distribution_is_refused_by_name():
    """An actor network with no probabilistic module (its distribution unknown): refused by name,
    not an IndexError."""
    norm, pol, val, actor, critic = _parts()
    loss = ClipPPOLoss(actor, critic)
    loss.actor_network = Seq(norm, Mod(pol, ["observation_normalized"], ["loc", "scale"]))
    with pytest.raises(UnsupportedByFusedUpdate, match="^" + _refusal(
            "an actor with distribution_class=None",
            "use IndependentNormal (continuous) or torch.distributions.Categorical (discrete)")):
        FusedPPOObjective.from_loss(loss, normalizer=norm, policy_head=pol, value_head=val)
