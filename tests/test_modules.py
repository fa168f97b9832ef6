"""The gate, the fusion module, Hungarian matching and the model's geometry, against references."""
import itertools
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from uniuncer_mini.experiment.train import planner_input_cache, planning_anchors
from uniuncer_mini.geometry import box_to_vertices
from uniuncer_mini.models.baselines import EgoMLP, constant_velocity
from uniuncer_mini.models.fusion import CrossAttention, UncertaintyFusion
from uniuncer_mini.models.gate import UncertaintyGate
from uniuncer_mini.models.interface import predict_plans, select_plan, to_batch
from uniuncer_mini.models.losses import planning_terms
from uniuncer_mini.models.matching import match, vertex_cost
from uniuncer_mini.models.model import (BEV_CENTRE, BEV_HALF, CURRENT_CHANNELS, DYNAMIC_CHANNELS, MOTION_CHANNELS,
                                        CONTROL_SCALE, AgentPatch, InstrumentPlanner, MiniSparseDrive, ModelConfig, box_vertices,
                                        make_planner, velocity_readout)
from uniuncer_mini.models.planner import VELOCITY_UNIT, PlannerEnsemble, dataset_perception
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate
from uniuncer_mini.world.observe import N_HIST
from uniuncer_mini.world.sensor import CHANNELS, VELOCITY_FOOTPRINT, VELOCITY_HALF_LEVELS, VELOCITY_RANGE


@pytest.fixture(scope="module")
def scenes():
    return generate(WorldConfig(), 6, seed=5, progress=False)


def _model(scenes, **flags):
    torch.manual_seed(0)
    anchors = planning_anchors(scenes, 6, 0)
    model = MiniSparseDrive if flags.get("perception", "learned") == "learned" else InstrumentPlanner
    return model(ModelConfig(**flags), anchors).eval()


def test_gate_shapes_range_and_bias():
    q = torch.randn(3, 10, 16)
    g = UncertaintyGate(16, steps=4, target="temporal")(q)
    assert g.shape == (3, 4) and torch.all((g > 0) & (g < 1))
    g = UncertaintyGate(16, steps=4, target="ego", features=8)(q)
    assert g.shape == (3, 4, 8) and torch.all((g > 0) & (g < 1))
    code = UncertaintyGate(16, 4, "temporal", bias_init=1.0)
    torch.nn.init.zeros_(code.gate.weight)
    assert torch.allclose(code(q), torch.sigmoid(torch.tensor(1.0)).expand(3, 4))
    history = torch.ones(3, 5, 4, 16)
    gated = UncertaintyGate.apply(torch.tensor([[0.0, 0.5, 1.0, 1.0]]).expand(3, 4), history)
    assert gated[:, :, 0].abs().sum() == 0 and torch.allclose(gated[:, :, 1], torch.full((3, 5, 16), 0.5))


def _close_gate(model):
    torch.nn.init.zeros_(model.planner.gate.gate.weight)
    torch.nn.init.constant_(model.planner.gate.gate.bias, -1e4)   # sigmoid -> 0: the gate removes all history


def test_a_closed_temporal_gate_removes_history(scenes):
    """The gate weighs the planner's temporal features; the frame t-3 reaches nothing else (t-1
    and t-2 also enter perception, whose motion estimate is not gated, as in SparseDrive)."""
    model = _model(scenes, s_uncer=True, d_uncer=True, uncer_gate=True, gate_target="temporal")
    batch = to_batch(scenes, slice(0, 4))
    altered = dict(batch, raster=batch["raster"].clone())
    past = list(DYNAMIC_CHANNELS[0])
    assert not set(past) & set(CURRENT_CHANNELS)
    altered["raster"][:, past] = torch.rand_like(altered["raster"][:, past])
    with torch.no_grad():
        open_a, open_b = model(batch)["trajectories"], model(altered)["trajectories"]
        assert not torch.allclose(open_a, open_b)       # with the gate open, the past frames matter
        _close_gate(model)
        torch.testing.assert_close(model(batch)["trajectories"], model(altered)["trajectories"])


def test_a_closed_ego_gate_removes_ego_status_but_not_the_prior(scenes):
    """The ego gate weighs the status the planner reads; the plans are still extrapolated from the
    status as measured (constant velocity), whatever the gate says."""
    model = _model(scenes, d_uncer=True, uncer_gate=True, gate_target="ego")
    batch = to_batch(scenes, slice(0, 4))
    altered = dict(batch, ego_status=batch["ego_status"] + torch.randn_like(batch["ego_status"]))

    def departure(b):  # the plans less their kinematic prior
        out = model(b)
        return out["trajectories"] - out["prior"][:, None, None]
    with torch.no_grad():
        assert not torch.allclose(departure(batch), departure(altered))
        _close_gate(model)
        assert model(batch)["gate"].shape == (4, 4, 8)
        torch.testing.assert_close(model(batch)["prior"], constant_velocity(batch["ego_status"], 6))
        torch.testing.assert_close(departure(batch), departure(altered))


def test_the_diffusion_planners_prior_ignores_its_ego_gate(scenes):
    model = _model(scenes, planner="diffusiondrive", d_uncer=True, uncer_gate=True, gate_target="ego",
                   diffusion_status="history")
    batch = to_batch(scenes, slice(0, 4))
    with torch.no_grad():
        _close_gate(model)
        torch.testing.assert_close(model(batch)["prior"], constant_velocity(batch["ego_status"], 6))


@pytest.mark.parametrize("fusion_input", ["vertices", "scale"])
def test_fusion_shapes_and_attention(fusion_input):
    fusion = UncertaintyFusion(16, ("map", "agent"), heads=4, fusion_input=fusion_input)
    fusion.record_weights = True
    q, mu, b = torch.randn(2, 7, 16), torch.randn(2, 7, 20, 2) * 10, torch.rand(2, 7, 20, 2) + 0.1
    out = fusion("map", q, mu, b)
    assert out.shape == q.shape
    weights = fusion.last_weights["map"]
    assert weights.shape == (2, 7, 8) and torch.allclose(weights.sum(-1), torch.ones(2, 7))  # + the null key
    out_agent = fusion("agent", torch.randn(2, 3, 16), mu[:, :3, :5], b[:, :3, :5])
    assert out_agent.shape == (2, 3, 16)
    # the fused queries depend on the scales
    assert not torch.allclose(out, fusion("map", q, mu, b * 3))


@pytest.mark.parametrize("residual", ["norm", "zero_init"])
@pytest.mark.parametrize("fusion_input", ["vertices", "scale"])
@pytest.mark.parametrize("batch", [1, 3])
def test_both_branches_in_one_call_equal_the_module_branch_by_branch(residual, fusion_input, batch):
    """fuse without gradients (one call over both branches, padded to the longer one) gives what
    forward gives per branch, with masked keys, a branch with no keys at all, and branches of
    different lengths and vertex counts, also after the weights change in place; with gradients
    fuse is forward per branch."""
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("map", "agent"), heads=4, fusion_input=fusion_input, residual=residual)
    for combine, norm in zip(fusion.combine.values(), fusion.norm.values()):
        torch.nn.init.normal_(combine.out.weight)         # zero_init starts at zero: make the output count
        if residual == "norm":
            torch.nn.init.normal_(norm.weight)
            torch.nn.init.normal_(norm.bias)
    inputs = {"map": (torch.randn(batch, 6, 16), torch.randn(batch, 6, 20, 2) * 10, torch.rand(batch, 6, 20, 2) + 0.05,
                      torch.rand(batch, 6) > 0.4),
              "agent": (torch.randn(batch, 4, 16), torch.randn(batch, 4, 5, 2) * 10, torch.rand(batch, 4, 5, 2) + 0.05,
                        torch.zeros(batch, 4, dtype=torch.bool))}
    for step in range(2):  # the second time after an in-place update, which the stacked weights must follow
        if step:
            with torch.no_grad():
                fusion.combine["map"].key_value.weight.mul_(2)
        branch_by_branch = {name: fusion(name, *args) for name, args in inputs.items()}
        with torch.no_grad():
            merged = fusion.fuse(inputs)
        for name, out in branch_by_branch.items():
            torch.testing.assert_close(merged[name], out.detach(), rtol=1e-5, atol=1e-5)
    for name, out in fusion.fuse(inputs).items():
        assert out.requires_grad and torch.equal(out, branch_by_branch[name])


def test_uncertainty_encoder_is_pointnet_relu_then_max_in_values_and_gradients():
    """Uncer_enc as PointNet writes it, ReLU on every vertex then max over the element's vertices,
    equals ours (max, then ReLU) bit for bit, forward and backward, ties between duplicated
    vertices and elements with no positive pre-activation included."""
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("map",), heads=4)
    mu, b = torch.randn(3, 6, 20, 2) * 10, torch.rand(3, 6, 20, 2) + 0.1
    mu[:, :, 10:], b[:, :, 10:] = mu[:, :, :1], b[:, :, :1]  # duplicated vertices: ties in the max
    mu[0, 0], b[0, 0] = -1e3, 1e-3                           # far out: many channels below 0 on every vertex
    assert (fusion.vertex_layer(torch.cat([mu / 10, b.log()], -1))[0, 0] < 0).all(-2).any()

    mu.requires_grad_(True)
    b.requires_grad_(True)  # in the joint stage the planner's loss reaches the heads through the encoder

    def grads(encode):
        fusion.zero_grad()
        mu.grad = b.grad = None
        out = encode()
        (out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
        return out.detach(), [p.grad.clone() for p in fusion.parameters() if p.grad is not None] + [mu.grad, b.grad]
    ours, ours_grads = grads(lambda: fusion.encode(mu, b))
    pointnet, pointnet_grads = grads(lambda: fusion.element_layer(
        torch.relu(fusion.vertex_layer(torch.cat([mu / 10, b.log()], -1))).amax(-2)))
    assert torch.equal(ours, pointnet)
    assert len(ours_grads) == 6 and all(torch.equal(g, h) for g, h in zip(ours_grads, pointnet_grads))


def test_concat_fusion_is_each_query_with_its_own_element_by_hand():
    """The official code's fusion: LayerNorm(q + MLP([q, E^u])), E^u the element's own feature;
    another element's b leaves a query untouched, where attention mixes the whole branch."""
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("map",), heads=4, mode="concat")
    q, mu, b = torch.randn(2, 7, 16), torch.randn(2, 7, 20, 2) * 10, torch.rand(2, 7, 20, 2) + 0.1
    enc = fusion.element_layer(torch.relu(fusion.vertex_layer(torch.cat([mu / 10, b.log()], -1))).amax(-2))
    first, _, second = fusion.combine["map"]
    by_hand = F.layer_norm(q + second(torch.relu(first(torch.cat([q, enc], -1)))), (16,),
                           fusion.norm["map"].weight, fusion.norm["map"].bias)
    torch.testing.assert_close(fusion("map", q, mu, b), by_hand)
    other = b.clone()
    other[:, 3] *= 5
    changed = (fusion("map", q, mu, other) - fusion("map", q, mu, b)).abs().amax(-1) > 1e-6
    assert changed[:, 3].all() and not changed[:, [0, 1, 2, 4, 5, 6]].any()
    attention = UncertaintyFusion(16, ("map",), heads=4)
    assert ((attention("map", q, mu, other) - attention("map", q, mu, b)).abs().amax(-1) > 1e-6).all()


def test_film_fusion_scales_and_shifts_each_query_by_its_own_feature_by_hand():
    """FiLM (ours): LayerNorm(q + q * gamma + beta), (gamma, beta) an MLP of the element's own E^u;
    another element's b leaves a query untouched."""
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("agent",), heads=4, mode="film")
    q, mu, b = torch.randn(2, 6, 16), torch.randn(2, 6, 5, 2) * 10, torch.rand(2, 6, 5, 2) + 0.1
    enc = fusion.element_layer(torch.relu(fusion.vertex_layer(torch.cat([mu / 10, b.log()], -1))).amax(-2))
    first, _, second = fusion.combine["agent"]
    gamma, beta = second(torch.relu(first(enc)))[..., :16], second(torch.relu(first(enc)))[..., 16:]
    by_hand = F.layer_norm(q + q * gamma + beta, (16,), fusion.norm["agent"].weight, fusion.norm["agent"].bias)
    torch.testing.assert_close(fusion("agent", q, mu, b), by_hand)
    other = b.clone()
    other[:, 2] *= 5
    changed = (fusion("agent", q, mu, other) - fusion("agent", q, mu, b)).abs().amax(-1) > 1e-6
    assert changed[:, 2].all() and not changed[:, [0, 1, 3, 4, 5]].any()


@pytest.mark.parametrize("mode", ["attention", "concat", "film"])
def test_a_zero_initialised_fusion_starts_as_the_identity_and_learns(mode):
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("agent",), heads=4, mode=mode, residual="zero_init")
    q, mu, b = torch.randn(2, 4, 16), torch.randn(2, 4, 5, 2), torch.rand(2, 4, 5, 2) + 0.1
    q.requires_grad_(True)
    out = fusion("agent", q, mu, b)
    torch.testing.assert_close(out, q)
    out.square().sum().backward()                        # the zeroed last layer still gets a gradient
    last = fusion.combine["agent"].out if mode == "attention" else fusion.combine["agent"][-1]
    assert last.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("record_weights", [False, True])
def test_cross_attention_matches_torch_multihead_attention(record_weights):
    torch.manual_seed(0)
    ours, reference = CrossAttention(16, 4), torch.nn.MultiheadAttention(16, 4, batch_first=True)
    with torch.no_grad():
        reference.in_proj_weight.copy_(torch.cat([ours.query.weight, ours.key_value.weight]))
        reference.in_proj_bias.copy_(torch.cat([ours.query.bias, ours.key_value.bias]))
        reference.out_proj.weight.copy_(ours.out.weight)
        reference.out_proj.bias.copy_(ours.out.bias)
    x, memory = torch.randn(3, 5, 16), torch.randn(3, 7, 16)
    keep = torch.rand(3, 7) > 0.4
    keep[:, 0] = True
    for mask in (None, keep):
        out, weights = ours(x, memory, mask, record_weights)
        expected, expected_weights = reference(x, memory, memory, need_weights=True,
                                               key_padding_mask=None if mask is None else ~mask)
        torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
        if record_weights:
            torch.testing.assert_close(weights, expected_weights, rtol=1e-5, atol=1e-6)


def test_box_vertices_match_geometry():
    boxes = np.array([[1.0, 2.0, 1.8, 4.5, 0.3], [-5.0, 0.5, 0.6, 0.6, -2.5], [10.0, -3.0, 2.5, 10.0, 3.1]])
    torch.testing.assert_close(box_vertices(torch.tensor(boxes)), torch.tensor(box_to_vertices(boxes)))


def test_hungarian_matching_equals_brute_force():
    g = torch.Generator().manual_seed(3)
    for trial in range(20):
        n_q, n_g = 5, int(torch.randint(1, 5, (1,), generator=g))
        logits = torch.randn(1, n_q, 4, generator=g)
        pred = torch.randn(1, n_q, 3, 2, generator=g) * 3
        gt_class = torch.full((1, 6), -1)
        slots = torch.randperm(6, generator=g)[:n_g]
        gt_class[0, slots] = torch.randint(0, 3, (n_g,), generator=g)
        gt = torch.randn(1, 6, 3, 2, generator=g) * 3
        symmetric = trial % 2 == 0
        (q, s, _), = match(logits, pred, gt_class, gt, symmetric)
        geo, _ = vertex_cost(pred[0], gt[0, slots], symmetric)
        cost = (geo - 2.0 * logits[0].softmax(-1)[:, gt_class[0, slots]]).numpy()
        best = min(sum(cost[p[j], j] for j in range(n_g)) for p in itertools.permutations(range(n_q), n_g))
        column = {int(slot): j for j, slot in enumerate(slots)}
        assert sum(cost[qi, column[si]] for qi, si in zip(q, s)) == pytest.approx(best, abs=1e-5)


@pytest.mark.parametrize("symmetric", [True, False])
def test_a_batch_is_matched_as_each_sample_alone(symmetric):
    """match computes the batch's costs in one call, padding slots included; every sample's
    matching equals its own (a batch of one, which the brute-force test checks), a sample with
    no object included, and its costs over its real slots equal vertex_cost on them bit for bit."""
    g = torch.Generator().manual_seed(5)
    B, Q, G = 6, 7, 5
    logits, pred = torch.randn(B, Q, 4, generator=g), torch.randn(B, Q, 3, 2, generator=g) * 3
    gt = torch.randn(B, G, 3, 2, generator=g) * 3
    gt_class = torch.where(torch.rand(B, G, generator=g) < 0.6, torch.randint(0, 3, (B, G), generator=g), -1)
    gt_class[0] = -1
    batched = match(logits, pred, gt_class, gt, symmetric)
    assert len(batched[0][0]) == 0
    for i, (q, s, rev) in enumerate(batched):
        (q1, s1, rev1), = match(logits[i:i + 1], pred[i:i + 1], gt_class[i:i + 1], gt[i:i + 1], symmetric)
        assert np.array_equal(q, q1) and np.array_equal(s, s1) and np.array_equal(rev, rev1)
        slots = torch.nonzero(gt_class[i] >= 0).squeeze(1)
        assert torch.equal(vertex_cost(pred, gt, symmetric)[0][i][:, slots], vertex_cost(pred[i], gt[i, slots], symmetric)[0])


def test_oracle_fusion_receives_the_true_scale(scenes, monkeypatch):
    model = _model(scenes, s_uncer=True, d_uncer=True, uncertainty_source="oracle")
    batch = to_batch(scenes, slice(0, 2))
    seen = {}
    original = model.planner.fusion.fuse

    def spy(inputs):
        seen.update({branch: b for branch, (q, mu, b, keep) in inputs.items()})
        return original(inputs)
    monkeypatch.setattr(model.planner.fusion, "fuse", spy)
    with torch.no_grad():
        out = model(batch)
    for i, (q, g, rev) in enumerate(out["agent_matches"]):
        torch.testing.assert_close(seen["agent"][i, q], batch["agent_scale"][i, g])
    for i, (q, g, rev) in enumerate(out["map_matches"]):
        true = batch["map_scale"][i, g]
        true = torch.where(torch.as_tensor(rev)[:, None, None], true.flip(-2), true)
        torch.testing.assert_close(seen["map"][i, q], true)
    with pytest.raises(ValueError, match="oracle"):
        model({"raster": batch["raster"], "ego_status": batch["ego_status"]})


def test_fusion_ignores_elements_outside_the_keep_mask_and_survives_an_empty_branch():
    torch.manual_seed(0)
    fusion = UncertaintyFusion(16, ("agent",))
    q, mu, b = torch.randn(2, 4, 16), torch.randn(2, 4, 5, 2), torch.rand(2, 4, 5, 2) + 0.1
    keep = torch.tensor([[True, True, False, False], [False] * 4])
    changed = b.clone()
    changed[~keep] = 7.0                                  # what is not kept must not matter
    out = fusion("agent", q, mu, b, keep)
    torch.testing.assert_close(out, fusion("agent", q, mu, changed, keep))
    assert torch.isfinite(out).all()                       # the second scene has no key but the null one


@pytest.mark.parametrize("reads", ["all", "decoded", "decoded_temporal"])
def test_a_planner_reading_the_decoded_elements_ignores_queries_and_history(scenes, reads):
    model = _model(scenes, planner_reads=reads, d_uncer=True, uncer_gate=True,
                   gate_target="temporal" if reads == "decoded_temporal" else "ego")
    batch = to_batch(scenes, slice(0, 3))
    with torch.no_grad():
        out = model._perceive(batch["raster"])
        inputs = model.planner_inputs(batch, out)
        noisy = dict(out, map_query=torch.randn_like(out["map_query"]), agent_query=torch.randn_like(out["agent_query"]))
        a = model.planner(**inputs)["trajectories"]
        b = model.planner(**model.planner_inputs(batch, noisy))["trajectories"]
    if reads == "decoded":
        assert inputs["temporal"] is None and "map_query" not in inputs["perception"] and model.temporal_encoder is None
        torch.testing.assert_close(a, b)                # the decoder features do not reach the planner
    elif reads == "decoded_temporal":                   # the temporal features do, the decoder features do not
        assert inputs["temporal"] is not None and "map_query" not in inputs["perception"]
        torch.testing.assert_close(a, b)
        assert model.planner(**inputs)["gate"].shape == (3, N_HIST)
    else:
        assert inputs["temporal"] is not None and not torch.allclose(a, b)


def test_instrument_perception_without_noise_is_the_ground_truth():
    """At noise_mult 0 the sensor renders the truth: the sensor instrument sees exactly the
    ground-truth instrument's inputs, and the planner gives the same plans."""
    data = generate(WorldConfig(noise_mult=0.0), 12, seed=2, progress=False)
    batch = to_batch(data, slice(0, 4))
    gt, sensor = dataset_perception(batch, "ground_truth"), dataset_perception(batch, "sensor")
    for key in gt:
        torch.testing.assert_close(gt[key], sensor[key])
    anchors = planning_anchors(data, 6, 0)
    torch.manual_seed(0)
    model = InstrumentPlanner(ModelConfig(perception="ground_truth"), anchors).eval()
    torch.manual_seed(0)
    twin = InstrumentPlanner(ModelConfig(perception="sensor"), anchors).eval()
    with torch.no_grad():
        torch.testing.assert_close(model(batch)["trajectories"], twin(batch)["trajectories"])
    assert not torch.equal(batch["raster"], torch.zeros_like(batch["raster"]))  # (the raster is there, unread)


def test_the_constant_control_fuses_the_same_b_everywhere_and_ignores_the_true_one(scenes):
    torch.manual_seed(0)
    cfg = ModelConfig(perception="sensor", s_uncer=True, d_uncer=True, uncertainty_source="constant")
    model = InstrumentPlanner(cfg, planning_anchors(scenes, 6, 0)).eval()
    batch = to_batch(scenes, slice(0, 3))
    inputs = model.planner_inputs(batch)
    for key in ("map_b", "agent_b"):
        assert inputs["perception"][key].shape == batch[key.replace("_b", "_scale")].shape
        assert (inputs["perception"][key] == CONTROL_SCALE).all()
    rescaled = dict(batch, map_scale=batch["map_scale"] * 4, agent_scale=batch["agent_scale"] * 4)
    with torch.no_grad():
        torch.testing.assert_close(model(batch)["trajectories"], model(rescaled)["trajectories"])


def test_token_scale_starts_as_the_planner_without_b_and_then_reads_each_vertex_log_b_by_hand(scenes):
    """token_scale: each token's MLP gets W_b log b added to its first layer, W_b zero at the start:
    with the weights of a planner without b it plans exactly what that planner plans; with W_b
    drawn, its tokens are last(relu(first([vertices / 10, class probabilities, (velocity)]) + W_b
    log b)), built here by hand, and the plan follows b."""
    anchors = planning_anchors(scenes, 6, 0)
    torch.manual_seed(0)
    blind = InstrumentPlanner(ModelConfig(perception="sensor"), anchors).eval()
    model = InstrumentPlanner(ModelConfig(perception="sensor", token_scale=True), anchors).eval()
    missing, unexpected = model.load_state_dict(blind.state_dict(), strict=False)
    assert not unexpected and all(".scale_input." in k for k in missing)
    batch = to_batch(scenes, slice(0, 3))
    rescaled = dict(batch, map_scale=batch["map_scale"] * 4, agent_scale=batch["agent_scale"] * 4)
    with torch.no_grad():
        torch.testing.assert_close(model(batch)["trajectories"], blind(batch)["trajectories"])
        torch.testing.assert_close(blind(batch)["trajectories"], blind(rescaled)["trajectories"])
        for scale_input in model.planner.scale_input.values():
            scale_input.linear.weight.normal_(0, 0.3)
        p = model.planner_inputs(batch)["perception"]
        planner = model.planner
        real_map, real_agent = batch["map_class"] >= 0, batch["agent_class"] >= 0  # padding (b = 0) is masked out
        map_in = torch.cat([batch["map_noisy"].flatten(-2) / 10, p["map_prob"]], -1)[real_map]
        agent_in = torch.cat([batch["agent_noisy"].flatten(-2) / 10, p["agent_prob"],
                              batch["agent_velocity_measured"] / VELOCITY_UNIT], -1)[real_agent]
        map_b, agent_b = batch["map_scale"].log().flatten(-2)[real_map], batch["agent_scale"].log().flatten(-2)[real_agent]
        map_t, _, agent_t, _ = planner.tokens(p)
        for tokens, mlp, x, log_b, branch in ((map_t[real_map], planner.map_token, map_in, map_b, "map"),
                                              (agent_t[real_agent], planner.agent_token, agent_in, agent_b, "agent")):
            by_hand = mlp[2](torch.relu(mlp[0](x) + log_b @ planner.scale_input[branch].linear.weight.T))
            torch.testing.assert_close(tokens, by_hand)
        assert not torch.allclose(model(batch)["trajectories"], model(rescaled)["trajectories"])


def test_the_planner_ignores_padding_slots(scenes):
    """Padding agents and map elements are masked out: what they hold does not change the plan."""
    torch.manual_seed(0)
    model = InstrumentPlanner(ModelConfig(perception="ground_truth"), planning_anchors(scenes, 6, 0)).eval()
    batch = to_batch(scenes, slice(0, 3))
    altered = dict(batch, agent_vertices=batch["agent_vertices"].clone(), map_points=batch["map_points"].clone())
    altered["agent_vertices"][batch["agent_class"] < 0] = 99.0
    altered["map_points"][batch["map_class"] < 0] = -99.0
    with torch.no_grad():
        torch.testing.assert_close(model(batch)["trajectories"], model(altered)["trajectories"])


def test_agent_patches_are_the_raster_pixels_around_the_centre():
    """With the centre on a pixel centre, the bilinear patch is exactly the raster's pixels around
    it (rows along x, columns along y), read directly by index; outside the raster it is 0."""
    patch = AgentPatch(d=8)
    cfg = WorldConfig()
    raster = torch.rand(2, len(CHANNELS), *cfg.grid_shape)
    i, j = torch.tensor([[30, 5], [12, 40]]), torch.tensor([[20, 60], [33, 2]])   # (B, A) pixel indices
    centre = torch.stack([cfg.bev_x[0] + (i + 0.5) * cfg.resolution, cfg.bev_y[0] + (j + 0.5) * cfg.resolution], -1)
    patches = patch.patches(raster, centre.float())                   # (B * A, C, P, P)
    half = AgentPatch.PATCH // 2
    padded = torch.nn.functional.pad(raster[:, MOTION_CHANNELS], (half, half, half, half))
    for b, a in itertools.product(range(2), range(2)):
        expected = padded[b, :, i[b, a]:i[b, a] + 2 * half + 1, j[b, a]:j[b, a] + 2 * half + 1]
        torch.testing.assert_close(patches[b * 2 + a], expected)


def test_velocity_readout_decodes_the_velocity_sensor():
    """At the rendered centres of a world, the readout finds every agent's measured velocity within
    half a uint8 level, where no other rendered centre is nearer (else that agent's); off the
    raster it finds nothing."""
    cfg = WorldConfig()
    data = generate(cfg, 30, seed=4, progress=False)
    raster = torch.as_tensor(data["raster"]).float() / 255
    centre = torch.as_tensor(data["agent_noisy"][:, :, 4])
    readout = velocity_readout(raster, centre)
    valid = torch.as_tensor(data["agent_class"] >= 0)
    distance = (centre[:, :, None] - centre[:, None]).norm(dim=-1)
    alone = valid & ((distance < 2 * VELOCITY_FOOTPRINT) & valid[:, None]).sum(-1).eq(1)
    inside = ((centre - BEV_CENTRE).abs() < BEV_HALF).all(-1)
    pick = alone & inside
    assert pick.sum() > 100
    assert (readout[..., 2][pick] == 1).all()
    measured = torch.as_tensor(data["agent_velocity_measured"])[pick].clamp(-VELOCITY_RANGE, VELOCITY_RANGE)
    half_level = VELOCITY_RANGE / VELOCITY_HALF_LEVELS / 2
    torch.testing.assert_close(readout[..., :2][pick] * VELOCITY_UNIT, measured, atol=half_level + 1e-4, rtol=0)
    far = velocity_readout(raster, torch.full_like(centre, 100.0))
    assert (far == 0).all()


def test_velocity_readout_takes_the_nearest_reading_within_reach():
    """Brute force over the pixels around centres scattered near the agents: the readout is the
    reading of the held pixel whose centre is nearest, among the pixels at most `reach` rows and
    columns from the one under the centre."""
    cfg = WorldConfig()
    data = generate(cfg, 6, seed=5, progress=False)
    raster = torch.as_tensor(data["raster"]).float() / 255
    gen = torch.Generator().manual_seed(0)
    centre = torch.as_tensor(data["agent_noisy"][:, :, 4]) + 3 * torch.randn(6, data["agent_noisy"].shape[1], 2, generator=gen)
    reach = 2
    readout = velocity_readout(raster, centre, reach)
    found = readout[..., 2][torch.as_tensor(data["agent_class"] >= 0)]
    assert 0.2 < found.mean() < 0.9                        # near agents, centres that find a reading and some that do not
    first = CHANNELS.index("velocity_x_t0")
    held = data["raster"][:, first:first + 2]
    h, w = cfg.grid_shape
    for b, a in np.ndindex(*centre.shape[:2]):
        x, y = centre[b, a].tolist()
        i0, j0 = math.floor((x - cfg.bev_x[0]) / cfg.resolution), math.floor((y - cfg.bev_y[0]) / cfg.resolution)
        best = None
        for i in range(i0 - reach, i0 + reach + 1):
            for j in range(j0 - reach, j0 + reach + 1):
                if 0 <= i < h and 0 <= j < w and held[b, 0, i, j] > 0:
                    d = (cfg.bev_x[0] + (i + 0.5) * cfg.resolution - x) ** 2 + (cfg.bev_y[0] + (j + 0.5) * cfg.resolution - y) ** 2
                    if best is None or d < best[0]:
                        best = (d, held[b, :, i, j].astype(float))
        decoded = ((best[1] - 1) / VELOCITY_HALF_LEVELS - 1) * VELOCITY_RANGE / VELOCITY_UNIT if best else None
        expected = [0.0, 0.0, 0.0] if best is None else [*decoded, 1.0]
        torch.testing.assert_close(readout[b, a], torch.tensor(expected, dtype=readout.dtype), atol=1e-5, rtol=0)


@pytest.mark.parametrize("flags", [{}, {"s_uncer": True, "d_uncer": True, "uncertainty_source": "oracle"},
                                   {"perception": "sensor", "d_uncer": True}])
def test_planner_input_cache_is_what_the_forward_pass_feeds_the_planner(scenes, flags):
    """The planner stage's cache (planner_inputs, no matching or planner unless oracle b needs
    matching) holds exactly the inputs the whole forward pass gives the planner."""
    model = _model(scenes, **flags)
    cache = planner_input_cache(model, scenes, batch_size=4)
    with torch.no_grad():
        full = model(to_batch(scenes, slice(0, len(scenes["raster"]))))["planner_inputs"]

    def tensors(inputs):
        return {k: v for k, v in inputs.items() if k != "perception"} | inputs["perception"]
    assert tensors(cache).keys() == tensors(full).keys()
    for key, value in tensors(full).items():
        torch.testing.assert_close(tensors(cache)[key], value, msg=key)


@pytest.mark.parametrize("kind", ["instrument", "ego_mlp"])
def test_a_planner_that_reads_no_raster_plans_and_trains_the_same_from_its_batch_keys(scenes, kind):
    """Oracle: the same planner on a batch of every array. Its own batch (batch_keys) leaves the
    raster out, and plans and losses are the same without it."""
    torch.manual_seed(0)
    model = (_model(scenes, perception="sensor", s_uncer=True, d_uncer=True, plan_clearance=1.0) if kind == "instrument"
             else EgoMLP().eval())
    assert "raster" not in model.batch_keys
    whole, own = to_batch(scenes, slice(0, 6)), to_batch(scenes, slice(0, 6), keys=model.batch_keys)
    assert set(own) == set(model.batch_keys)
    with torch.no_grad():
        expected = model.select_plan(model(whole), whole["command"]).numpy()
        np.testing.assert_array_equal(predict_plans(model, scenes), expected)  # one batch of the same 6
        model.train()
        torch.testing.assert_close(model.loss_terms(model(own), own), model.loss_terms(model(whole), whole))


def _ensemble(scenes, members):
    torch.manual_seed(1)
    return make_planner(ModelConfig(planner_ensemble=members, perception="ground_truth"), planning_anchors(scenes, 6, 0),
                        temporal=False).eval()


def test_an_ensemble_plans_the_mean_of_its_members_plans_and_trains_on_their_mean_loss(scenes):
    ensemble = _ensemble(scenes, 3)
    assert isinstance(ensemble, PlannerEnsemble) and len(ensemble.members) == 3
    batch = to_batch(scenes, slice(0, 4))
    inputs = {"perception": dataset_perception(batch, "ground_truth"), "ego_status": batch["ego_status"]}
    with torch.no_grad():
        out = ensemble(**inputs)
        members = [m(**inputs) for m in ensemble.members]
    by_hand = torch.stack([select_plan(m, batch["command"]) for m in members]).mean(0)
    assert torch.allclose(select_plan(out, batch["command"]), by_hand)
    assert len({round(float(select_plan(m, batch["command"]).abs().sum()), 4) for m in members}) == 3  # distinct inits
    loss, each = planning_terms(ensemble.anchors, out, batch), [planning_terms(ensemble.anchors, m, batch) for m in members]
    for name in loss:
        assert torch.allclose(loss[name], sum(t[name] for t in each) / 3)


def test_an_ensemble_of_copies_plans_what_one_member_plans(scenes):
    ensemble = _ensemble(scenes, 2)
    ensemble.members[1].load_state_dict(ensemble.members[0].state_dict())
    batch = to_batch(scenes, slice(0, 4))
    inputs = {"perception": dataset_perception(batch, "ground_truth"), "ego_status": batch["ego_status"]}
    with torch.no_grad():
        assert torch.allclose(select_plan(ensemble(**inputs), batch["command"]),
                              select_plan(ensemble.members[0](**inputs), batch["command"]))
    assert not isinstance(_ensemble(scenes, 1), PlannerEnsemble)  # one member: the plain planner, as before


def test_a_finer_raster_gets_a_finer_proposal_grid_and_readers_at_its_pixel_spacing():
    """At 0.5 m per pixel (96 x 96) the proposal grid is the BEV encoder's fine map (24 x 24 cells of
    2 m), the patch readers step 0.5 m, and a forward pass on the finer world's scenes runs."""
    cfg = WorldConfig(resolution=0.5)
    fine = generate(cfg, 6, seed=5, progress=False)
    assert fine["raster"].shape[-2:] == (96, 96)
    model = _model(fine, resolution=0.5, s_uncer=True, d_uncer=True, scale_evidence="patch")
    assert model.agent_proposals.grid == 24 and _model(fine).agent_proposals.grid == 16
    assert torch.allclose(model.agent_patch.offsets[0, 1] - model.agent_patch.offsets[0, 0], torch.tensor([0.0, 0.5]))
    with torch.no_grad():
        out = model(to_batch(fine, slice(0, 4)))
    assert out["trajectories"].shape[0] == 4 and torch.isfinite(out["trajectories"]).all()
