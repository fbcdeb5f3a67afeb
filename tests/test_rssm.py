"""RSSM structure, action alignment, resets and the no-action ablation (wolf_model/rssm.py)."""

import dataclasses

import pytest
import torch

from wolf_model.config import PRESETS, ModelConfig, get_config
from wolf_model.errors import ModelError
from wolf_model.rssm import RSSM, State, count_parameters, shift_actions

torch.set_num_threads(1)
MICRO = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)


def _inputs(b=2, t=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 3, (b, t, 96, 96), generator=g).to(torch.uint8)
    act = torch.randn(b, t, 4, generator=g)
    first = torch.zeros(b, t, dtype=torch.bool)
    first[:, 0] = True
    return obs, act, first


def test_presets_sizes_and_names():
    counts = {n: count_parameters(RSSM(c)) for n, c in PRESETS.items() if n in ("tiny", "12m")}
    assert counts["tiny"] <= 2_000_000
    assert counts["12m"] > 4 * counts["tiny"]
    c12 = get_config("12m")
    assert (c12.deter, c12.hidden, c12.classes, c12.depth, c12.stoch, c12.blocks) == (
        2048, 256, 16, 16, 32, 8,
    )  # fmt: skip
    assert (get_config("50m").deter, get_config("25m").hidden) == (4096, 384)
    assert get_config("tiny-noact").action_input is False
    with pytest.raises(ModelError):
        get_config("huge")
    with pytest.raises(ModelError):
        ModelConfig(deter=100, blocks=8)
    assert ModelConfig.from_dict(MICRO.to_dict()) == MICRO


def test_observe_and_decode_shapes():
    torch.manual_seed(0)
    m = RSSM(MICRO)
    obs, act, first = _inputs()
    post, prior, states = m.observe(obs, shift_actions(act, first), first)
    assert post.shape == prior.shape == (2, 4, 8, 4)
    assert states.h.shape == (2, 4, 64) and states.z.shape == (2, 4, 8, 4)
    # One-hot samples, 1 % uniform mix in the distributions.
    assert torch.allclose(states.z.sum(-1), torch.ones(2, 4, 8))
    assert post.exp().min() >= 0.01 / 4 - 1e-7
    assert torch.allclose(post.exp().sum(-1), torch.ones(2, 4, 8), atol=1e-5)
    skip = m.skip_sequence(obs, shift_actions(act, first), first)
    assert skip.shape == (2, 4, 96, 96)
    assert m.decode(states, skip).shape == (2, 4, 3, 96, 96)
    with pytest.raises(ValueError):
        m.decode(states)  # the shift decoder needs its skip
    s1, p1 = m.img_step(states.at(-1), act[:, -1])
    assert s1.h.shape == (2, 64) and p1.shape == (2, 8, 4)


def test_action_alignment_increment_t_enters_step_t_plus_1():
    torch.manual_seed(0)
    m = RSSM(MICRO)
    obs, act, first = _inputs(b=1, t=3)

    def run(a):
        return m.observe(obs, shift_actions(a, first), first, sample=False)[2]

    base = run(act)
    a2 = act.clone()
    a2[:, 0] += 1.0  # increment from step 0 to step 1
    changed = run(a2)
    assert torch.equal(base.h[:, 0], changed.h[:, 0])
    assert not torch.allclose(base.h[:, 1], changed.h[:, 1])
    a3 = act.clone()
    a3[:, -1] += 1.0  # increment after the last step: does not enter this sequence
    assert torch.equal(run(a3).h, base.h)
    # h_1 = f(h_0, z_0, action[0]) exactly.
    h1 = m.core(base.h[:, 0], base.z[:, 0], act[:, 0])
    assert torch.allclose(h1, base.h[:, 1], atol=1e-6)


def test_is_first_resets_state():
    torch.manual_seed(0)
    m = RSSM(MICRO)
    obs, act, first = _inputs(b=1, t=4)
    first[:, 2] = True
    prev = shift_actions(act, first)
    assert torch.all(prev[:, 2] == 0) and torch.all(prev[:, 0] == 0)
    states = m.observe(obs, prev, first, sample=False)[2]
    fresh = m.observe(obs[:, 2:], prev[:, 2:], first[:, 2:], sample=False)[2]
    assert torch.allclose(states.h[:, 2:], fresh.h, atol=1e-6)
    # A carried state is ignored where is_first is set, used where it is not.
    junk = State(torch.randn(1, 64), torch.zeros(1, 8, 4))
    again = m.observe(obs[:, 2:], prev[:, 2:], first[:, 2:], junk, sample=False)[2]
    assert torch.allclose(again.h, fresh.h, atol=1e-6)
    cont = m.observe(
        obs[:, 2:], prev[:, 2:], torch.zeros(1, 2, dtype=torch.bool), junk, sample=False
    )[2]
    assert not torch.allclose(cont.h, fresh.h)


def test_no_action_ablation_ignores_actions():
    torch.manual_seed(0)
    m = RSSM(dataclasses.replace(MICRO, action_input=False))
    assert m.in_a is None
    obs, act, first = _inputs(b=1, t=3)
    a = m.observe(obs, shift_actions(act, first), first, sample=False)[2]
    b = m.observe(obs, shift_actions(act * 5 + 1, first), first, sample=False)[2]
    assert torch.equal(a.h, b.h)


def test_action_normalisation_keeps_scale_below_d_max():
    m = RSSM(MICRO)
    n = m.normalize_action(torch.tensor([[1.5, 3.0, 6.0, -3.14159265]]))
    assert torch.allclose(n, torch.tensor([[0.5, 1.0, 1.0, -1.0]]), atol=1e-6)


def test_straight_through_gradient_and_seeded_sampling():
    torch.manual_seed(0)
    m = RSSM(MICRO)
    obs, act, first = _inputs(b=1, t=2)
    prev = shift_actions(act, first)
    z1 = m.observe(obs, prev, first, generator=torch.Generator().manual_seed(3))[2].z
    z2 = m.observe(obs, prev, first, generator=torch.Generator().manual_seed(3))[2].z
    assert torch.equal(z1, z2)
    states = m.observe(obs, prev, first)[2]
    (m.decode(states, m.skip_sequence(obs, prev, first))[..., 0, :, :].mean()).backward()
    assert m.post_net[-1].weight.grad is not None
    assert m.post_net[-1].weight.grad.abs().sum() > 0


def test_transpose_decoder_variant_shapes():
    m = RSSM(dataclasses.replace(MICRO, decoder="pure", decoder_upsample="transpose"))
    s = m.initial(3)
    assert m.decode(s).shape == (3, 3, 96, 96)
    with pytest.raises(ModelError):
        ModelConfig(decoder_upsample="bilinear")


def test_presets_paper_and_noact_suffixes():
    assert get_config("tiny").decoder == "shift"
    paper = get_config("tiny-paper")
    assert (paper.decoder, paper.encoder, paper.action_input) == ("pure", "pool", True)
    both = get_config("tiny-paper-noact")
    assert (both.decoder, both.action_input) == ("pure", False)
    assert get_config("tiny-noact-paper") == dataclasses.replace(both, name="tiny-noact-paper")
    for bad in ("tiny-noact-noact", "tiny-fast", "tiny-"):
        with pytest.raises(ModelError):
            get_config(bad)
    with pytest.raises(ModelError):
        ModelConfig(decoder="skip")
    assert ModelConfig.from_dict(both.to_dict()) == both


def test_skip_raster_is_the_shift_last_baseline():
    """The decoder's skip is exactly wolf_planner.observation.shift_window(O, -(dx, dy))."""
    import numpy as np

    from wolf_planner.observation import UNKNOWN, shift_window

    m = RSSM(MICRO)
    g = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 3, (6, 96, 96), generator=g)
    act = torch.tensor(
        [[0.0, 0, 0, 0], [1.3, -0.2, 0.1, 1.0], [-2.9, 2.9, 0, -3.1], [0.26, 0.0, 0, 0],
         [0.7812, -0.7812, 0, 0], [60.0, 0, 0, 0]]
    )  # fmt: skip
    skip = m.skip_raster(obs, act)
    for i in range(6):
        ref = shift_window(obs[i].numpy(), -act[i, :2].numpy(), fill=UNKNOWN)
        assert np.array_equal(skip[i].numpy(), ref), i
    invalid = m.skip_raster(obs, act, torch.tensor([True, False, True, True, True, True]))
    assert int(invalid[1].max()) == UNKNOWN
    noact = RSSM(dataclasses.replace(MICRO, action_input=False))
    assert torch.equal(noact.skip_raster(obs, act), obs)  # no action: the last obs unshifted


def _objective(cfg=MICRO):
    from wolf_model.losses import WorldModelObjective

    torch.manual_seed(0)
    return WorldModelObjective(RSSM(cfg), [1.0, 1.0, 1.0])


@pytest.mark.parametrize("skip_shift", ["round", "bilinear", "memory"])
def test_prior_prediction_of_o_t_plus_1_never_sees_o_t_plus_1(skip_shift):
    """No leakage: the prior decoding for step t+1 (trained by the pred term, used for
    prediction) is built from O_<=t and a_<=t. Perturbing O_{t+1}.. leaves it unchanged,
    while perturbing O_t changes it (the skip and the posterior do use O_t). For the
    whole-cell skip, the "-subcell" one and the "-memory" one (whose memory of step t+1 is
    built from O_<=t and a_<t only)."""
    if skip_shift == "memory":
        cfg = dataclasses.replace(MICRO, skip_shift="bilinear", memory=True)
    else:
        cfg = dataclasses.replace(MICRO, skip_shift=skip_shift)
    obj = _objective(cfg)
    if skip_shift == "memory":  # memory weights away from their zero start
        with torch.no_grad():
            for w in obj.rssm.decoder.memory_parameters():
                w.normal_()
    obs, act, first = _inputs(b=2, t=6, seed=4)
    t = 3
    _, _, _, prior = obj.decode_sequence(obs, act, first, sample=False)
    later = obs.clone()
    later[:, t + 1 :] = torch.randint(0, 3, later[:, t + 1 :].shape).to(obs.dtype)
    _, _, _, prior2 = obj.decode_sequence(later, act, first, sample=False)
    assert torch.equal(prior[:, : t + 2], prior2[:, : t + 2])  # steps <= t+1 unchanged
    assert not torch.equal(prior[:, t + 2 :], prior2[:, t + 2 :])
    earlier = obs.clone()
    earlier[:, t] = (earlier[:, t] + 1) % 3
    _, _, _, prior3 = obj.decode_sequence(earlier, act, first, sample=False)
    assert not torch.equal(prior[:, t + 1], prior3[:, t + 1])
    # the skip of step t+1 is O_t shifted by a_t: built from O_t and a_t only
    prev = shift_actions(act, first)
    skip = obj.rssm.skip_sequence(obs, prev, first)
    memory = None
    if skip_shift == "memory":  # the memory of step t from O_<=t and a_<t alone
        mems, offs = obj.rssm.memory_sequence(obs[:, : t + 1], prev[:, : t + 1], first[:, : t + 1])
        memory = (mems[:, t], offs[:, t])
        assert skip.shape == (2, 6, 6, 96, 96)
        # an earlier observation reaches the prediction of step t+1 through the memory too
        older = obs.clone()
        older[:, t - 2] = (older[:, t - 2] + 1) % 3
        skip4 = obj.rssm.skip_sequence(older, prev, first)
        assert torch.equal(skip4[:, t + 1, :3], skip[:, t + 1, :3])
        assert not torch.equal(skip4[:, t + 1, 3:], skip[:, t + 1, 3:])
    got = obj.rssm.skip_input(obs[:, t].long(), act[:, t], memory=memory)
    assert torch.equal(skip[:, t + 1], got)
    if skip_shift == "round":
        assert torch.equal(skip[:, t + 1], obj.rssm.skip_raster(obs[:, t].long(), act[:, t]))
    elif skip_shift == "bilinear":
        assert skip.shape == (2, 6, 3, 96, 96)
        assert torch.equal(skip[:, 0, 0], torch.ones(2, 96, 96))  # nothing before step 0
    else:
        assert torch.equal(skip[:, 0, 0], torch.ones(2, 96, 96))  # nothing before step 0
        assert torch.equal(skip[:, 0, 3], torch.ones(2, 96, 96))


def test_loss_has_prior_prediction_term_and_paper_objective_without_it():
    from wolf_model.losses import LossConfig, WorldModelObjective

    obs, act, first = _inputs(b=2, t=4, seed=2)
    mask = torch.ones(2, 4, dtype=torch.bool)
    obj = _objective()
    loss, metrics = obj(obs, act, first, mask, generator=torch.Generator().manual_seed(0))
    assert metrics["pred"] > 0
    paper = WorldModelObjective(obj.rssm, [1.0, 1.0, 1.0], LossConfig(pred_scale=0.0))
    loss0, m0 = paper(obs, act, first, mask, generator=torch.Generator().manual_seed(0))
    assert float(m0["pred"]) == 0.0
    assert torch.isclose(loss0, m0["occ"] + m0["dyn"] + 0.1 * m0["rep"])
    assert torch.isclose(
        loss, metrics["occ"] + metrics["pred"] + metrics["dyn"] + 0.1 * metrics["rep"]
    )


def test_untrained_shift_decoder_leans_towards_shift_last():
    m = RSSM(MICRO)
    obs = torch.randint(0, 3, (4, 96, 96), generator=torch.Generator().manual_seed(0))
    act = torch.tensor([[1.0, 2.0, 0, 0]]).expand(4, -1)
    skip = m.skip_raster(obs, act)
    with torch.no_grad():
        nxt, _ = m.img_step(m.initial(4), act)
        pred = m.decode(nxt, skip).argmax(1)
    assert (pred == skip).float().mean() > 0.9


def test_predict_probs_fold_the_calibration_exactly():
    m = RSSM(MICRO).eval()
    m.calib_temperature.fill_(1.7)
    m.calib_bias.copy_(torch.tensor([0.3, -0.5, 0.2]))
    obs = torch.randint(0, 3, (3, 96, 96), generator=torch.Generator().manual_seed(5))
    act = torch.randn(3, 4)
    with torch.no_grad():
        nxt, _ = m.img_step(m.initial(3), act)
        skip = m.skip_raster(obs, act)
        ref = m.calibrated_probs(m.decode(nxt, skip))
        got = m.predict_probs(nxt, skip)
    assert torch.allclose(ref, got, atol=1e-5)


def _branch_actions():
    """Shifts of every parity and sign, half-cell ties, and ones that leave the window."""
    g = torch.Generator().manual_seed(3)
    hand = torch.tensor(
        [[0.0, 0, 0, 0], [0.26, 0.0, 0, 0], [-0.7812, 0.7812, 0.2, 1.0], [2.9, -2.9, 0, -3.1],
         [49.9, 0, 0, 0], [0, -60.0, 0, 0], [-0.52, 1.04, 0, 0.3]]
    )  # fmt: skip
    return torch.cat([hand, 6.0 * torch.rand(9, 4, generator=g) - 3.0])


def test_skip_blocks_is_the_one_hot_of_skip_raster():
    """The inference path's skip (one gather from the last observation, 2 x 2-block order)
    is exactly the one-hot of skip_raster, for the action model and the no-action one."""
    from wolf_model.networks import skip_to_blocks

    obs = torch.randint(0, 3, (1, 96, 96), generator=torch.Generator().manual_seed(8))
    act = _branch_actions()
    for cfg in (MICRO, dataclasses.replace(MICRO, action_input=False)):
        m = RSSM(cfg)
        ref = skip_to_blocks(m.skip_raster(obs.expand(len(act), -1, -1), act), 3).float()
        got = m.skip_blocks(obs, act)
        assert got.shape == (len(act), 3, 4, 48, 48)
        assert torch.equal(got, ref)
    # the block order itself: [n, c, 2 dy + dx, i, j] is cell (2i + dy, 2j + dx)
    blocks = skip_to_blocks(obs, 3)
    assert bool(blocks[0, int(obs[0, 5, 8]), 2, 2, 4]) and bool(
        blocks[0, int(obs[0, 6, 9]), 1, 3, 4]
    )


def _trained_like(cfg=MICRO, seed=0):
    """An RSSM whose decoder maps are far from their initial values (a non-symmetric skip
    table, large block weights) and with a calibration, so every folded term matters."""
    torch.manual_seed(seed)
    m = RSSM(cfg).eval()
    with torch.no_grad():
        m.decoder.block.mul_(3.0)
        m.decoder.skip_logits.copy_(torch.randn(*m.decoder.skip_logits.shape) * 2.0)
        for conv in m.decoder.convs:
            conv.bias.normal_()
    m.calib_temperature.fill_(1.3)
    m.calib_bias.copy_(torch.tensor([0.4, -0.1, -0.3]))
    return m


def test_inference_decoder_matches_the_reference_forward():
    """ShiftDecoder.probs_from_blocks (folded maps, channels-last convolutions, strided pixel
    shuffle) gives softmax(forward(...) / T + b), the training-time decoder, on random
    states and skips; RSSM.predict_branches gives img_step + skip_raster + that reference."""
    from wolf_model.networks import skip_to_blocks

    m = _trained_like()
    g = torch.Generator().manual_seed(11)
    n = 5
    h = torch.randn(n, MICRO.deter, generator=g)
    z = torch.nn.functional.one_hot(
        torch.randint(0, MICRO.classes, (n, MICRO.stoch), generator=g), MICRO.classes
    ).float()
    skip = torch.randint(0, 3, (n, 96, 96), generator=g)
    with torch.no_grad():
        ref = m.calibrated_probs(m.decode(State(h, z), skip))
        got = m.decoder.probs_from_blocks(
            h, z.reshape(n, -1), skip_to_blocks(skip, 3), 1.0 / m.calib_temperature, m.calib_bias
        )
        assert got.shape == (n, 3, 96, 96)
        assert torch.allclose(got, ref, atol=2e-6), float((got - ref).abs().max())
        assert torch.allclose(m.predict_probs(State(h, z), skip), ref, atol=2e-6)
        # the planner's query from one posterior state and its observation
        obs = torch.randint(0, 3, (1, 96, 96), generator=g)
        state = State(h[:1], z[:1])
        act = _branch_actions()
        nxt, _ = m.img_step(State(h[:1].expand(len(act), -1), z[:1].expand(len(act), -1, -1)), act)
        ref = m.calibrated_probs(m.decode(nxt, m.skip_raster(obs.expand(len(act), -1, -1), act)))
        got = m.predict_branches(state, obs, act)
    assert torch.allclose(got, ref, atol=2e-6), float((got - ref).abs().max())
    assert not torch.allclose(got[0], got[3], atol=1e-2)  # the branches differ


SUBCELL = dataclasses.replace(MICRO, skip_shift="bilinear")


def test_subcell_skip_is_the_one_hot_at_the_exact_shift():
    """The "-subcell" skip: the one-hot of O translated by -(dx, dy) / cell, interpolated
    bilinearly between whole-cell shifts. Whole-cell increments give exactly the one-hot of
    shift_window's raster; a half-cell increment gives half of each neighbour; every cell
    sums to 1; invalid rows are all UNKNOWN; the no-action model does not shift."""
    assert get_config("tiny-subcell").skip_shift == "bilinear"
    assert get_config("tiny-subcell-noact").action_input is False
    with pytest.raises(ModelError):
        get_config("tiny-paper-subcell")  # the pure decoder has no skip
    with pytest.raises(ModelError):
        ModelConfig(skip_shift="nearest")
    m = RSSM(SUBCELL)
    g = torch.Generator().manual_seed(2)
    obs = torch.randint(0, 3, (4, 96, 96), generator=g)
    cell = SUBCELL.cell
    act = torch.tensor(
        [
            [2 * cell, -3 * cell, 0, 0],
            [0.5 * cell, 0, 0, 1.0],
            [1.3, -0.2, 0.1, 0],
            [60.0, 0, 0, 0],
        ],
        dtype=torch.float64,
    ).float()
    soft = m.skip_input(obs, act)
    assert soft.shape == (4, 3, 96, 96) and soft.dtype == torch.float32
    assert torch.allclose(soft.sum(1), torch.ones(4, 96, 96), atol=1e-6)
    hard = torch.nn.functional.one_hot(RSSM(MICRO).skip_raster(obs, act), 3).permute(0, 3, 1, 2)
    assert torch.allclose(soft[0], hard[0].float(), atol=1e-5)  # a whole-cell shift
    # half a cell along x: cell i is half O[i] (shift 0) and half O[i + 1] (shift -1)
    one = torch.nn.functional.one_hot(obs[1], 3).permute(2, 0, 1).float()
    ref = 0.5 * one[:, :95] + 0.5 * one[:, 1:]
    assert torch.allclose(soft[1][:, :95], ref, atol=1e-5)
    assert torch.equal(soft[3].argmax(0), torch.zeros(96, 96, dtype=torch.long))  # left it
    # the content moves by exactly -dx / cell (rounding cannot move it by 2.496 cells)
    frac = act[2, :2] / cell
    centre = lambda x: (x * torch.arange(96.0)[:, None]).sum() / x.sum()  # noqa: E731
    single = torch.zeros(1, 96, 96, dtype=torch.long)
    single[0, 40:44, 40:44] = 2
    moved = m.skip_input(single, act[2:3])[0, 2]
    assert abs(float(centre(moved)) - (41.5 - float(frac[0]))) < 1e-3
    invalid = m.skip_input(obs, act, torch.tensor([True, False, True, True]))
    assert torch.equal(invalid[1][0], torch.ones(96, 96))
    noact = RSSM(dataclasses.replace(SUBCELL, action_input=False))
    assert torch.equal(noact.skip_input(obs, act), obs)  # ids, unshifted


def test_subcell_inference_path_matches_the_reference_forward():
    """skip_blocks (four weighted gathers) is the block layout of skip_input, and
    predict_branches gives img_step + skip_input + the training-time decoder."""
    from wolf_model.networks import skip_to_blocks

    m = _trained_like(SUBCELL)
    g = torch.Generator().manual_seed(12)
    obs = torch.randint(0, 3, (1, 96, 96), generator=g)
    act = _branch_actions()
    soft = m.skip_input(obs.expand(len(act), -1, -1), act)
    assert torch.allclose(m.skip_blocks(obs, act), skip_to_blocks(soft, 3), atol=1e-6)
    h = torch.randn(1, SUBCELL.deter, generator=g)
    z = torch.nn.functional.one_hot(
        torch.randint(0, SUBCELL.classes, (1, SUBCELL.stoch), generator=g), SUBCELL.classes
    ).float()
    with torch.no_grad():
        nxt, _ = m.img_step(State(h.expand(len(act), -1), z.expand(len(act), -1, -1)), act)
        ref = m.calibrated_probs(m.decode(nxt, soft))
        got = m.predict_branches(State(h, z), obs, act)
        assert torch.allclose(m.predict_probs(nxt, soft), ref, atol=2e-6)
    assert torch.allclose(got, ref, atol=2e-6), float((got - ref).abs().max())


MEMORY = dataclasses.replace(MICRO, skip_shift="bilinear", memory=True)


def test_memory_presets_and_update_keep_the_most_recent_known_class():
    """The "-memory" memory: per cell the most recent known class among O_1..O_t, moved by
    each increment (whole cells shift it, the rest is carried as its sub-cell offset). On a
    world raster seen through windows that move by whole cells in one direction it is the
    world's latest observed class in the current window; sub-cell increments accumulate
    in the offset until they make a whole cell."""
    cfg = get_config("tiny-memory")
    assert cfg.memory and cfg.skip_shift == "bilinear" and cfg.skip_channels == 6
    assert get_config("tiny-subcell-memory") == dataclasses.replace(cfg, name="tiny-subcell-memory")
    for bad in ("tiny-memory-noact", "tiny-paper-memory"):
        with pytest.raises(ModelError):
            get_config(bad)
    with pytest.raises(ModelError):
        ModelConfig(memory=True)  # the whole-cell skip
    m = RSSM(MEMORY)
    cell = MEMORY.cell
    g = torch.Generator().manual_seed(5)
    world = torch.randint(1, 3, (96, 200), generator=g)
    seen = torch.zeros(96, 200, dtype=torch.long)  # the latest observed class per world cell
    obs, acts = [], []
    col = 0
    mem = off = None
    for t in range(8):
        step = int(torch.randint(0, 6, (1,), generator=g)) if t else 0
        col += step
        o = world[:, col : col + 96].clone()
        hole = torch.rand(96, 96, generator=g) < 0.6  # cells this scan does not see
        o[hole] = 0
        # this window's columns are world columns col..col+95 (the drone moves along +y)
        a = torch.tensor([[0.0, step * cell, 0.0, 0.0]])
        first = torch.tensor([t == 0])
        if t == 0:
            mem, off = o[None], torch.zeros(1, 2, dtype=torch.float64)
        mem, off = m.memory_update(mem, off, o[None], a, first)
        view = seen[:, col : col + 96]
        view[o != 0] = o[o != 0]
        assert torch.equal(mem[0], view), t
        assert torch.allclose(off, torch.zeros(1, 2, dtype=torch.float64), atol=1e-5)
        obs.append(o)
        acts.append(a[0])
    # the sequence form equals the step form (training and the predictor share it)
    o_seq = torch.stack(obs)[None]
    prev = torch.stack(acts)[None]
    mems, offs = m.memory_sequence(o_seq, prev, torch.zeros(1, 8, dtype=torch.bool))
    assert torch.equal(mems[0, -1], mem[0])
    # 0.3 cell a step along x: the offset carries -0.3, -0.6 -> a whole cell and +0.4, ...
    one = torch.zeros(1, 96, 96, dtype=torch.long)
    one[0, 50, 50] = 2
    empty = torch.zeros(1, 96, 96, dtype=torch.long)
    mem, off = m.memory_update(one, torch.zeros(1, 2, dtype=torch.float64), one,
                               torch.zeros(1, 4), torch.tensor([True]))  # fmt: skip
    rows = []
    for _ in range(3):
        a = torch.tensor([[0.3 * cell, 0.0, 0.0, 0.0]])
        mem, off = m.memory_update(mem, off, empty, a, torch.tensor([False]))
        rows.append((int(mem[0].argmax()) // 96, round(float(off[0, 0]), 6)))
    assert rows == [(50, -0.3), (49, 0.4), (49, 0.1)]
    # the skip translates the memory by the exact shift: increment plus offset
    soft = m.skip_input(empty, torch.zeros(1, 4), memory=(mem, off))
    assert soft.shape == (1, 6, 96, 96)
    centre = (soft[0, 5] * torch.arange(96.0)[:, None]).sum() / soft[0, 5].sum()
    assert abs(float(centre) - 49.1) < 1e-4  # 50 - 3 * 0.3 cells
    with pytest.raises(ValueError):
        m.skip_input(empty, torch.zeros(1, 4))  # a memory model needs its memory


def test_memory_inference_path_matches_the_training_path():
    """skip_blocks with the memory is the block layout of skip_input; the predictor, fed the
    observations one by one, keeps the memory that training builds for the sequence, and
    its prediction equals img_step + skip_sequence + the training-time decoder."""
    import numpy as np

    from wolf_model.inference import WorldModelPredictor
    from wolf_model.networks import skip_to_blocks

    m = _trained_like(MEMORY)
    with torch.no_grad():
        for w in m.decoder.memory_parameters():
            w.normal_(0.0, 0.5)
    obs, act, first = _inputs(b=1, t=6, seed=9)
    act[..., :2] *= 0.8  # sub-cell increments
    prev = shift_actions(act, first)
    with torch.no_grad():
        skip = m.skip_sequence(obs, prev, first)
        _, _, states = m.observe(obs, prev, first, sample=False)
    mems, offs = m.memory_sequence(obs, prev, first)
    t = 4
    cands = _branch_actions()
    memory = (mems[:, t], offs[:, t])
    n = len(cands)
    wide = (memory[0].expand(n, -1, -1), memory[1].expand(n, -1))
    soft = m.skip_input(obs[:, t].long().expand(n, -1, -1), cands, memory=wide)
    blocks = m.skip_blocks(obs[:, t].long(), cands, memory)
    assert blocks.shape == (len(cands), 6, 4, 48, 48)
    assert torch.allclose(blocks, skip_to_blocks(soft, 6), atol=1e-6)
    p = WorldModelPredictor(m)
    for i in range(t + 1):
        p.observe(obs[0, i].numpy(), prev[0, i].numpy() if i else None)
    got = p.predict(cands.numpy())
    with torch.no_grad():
        s = State(states.h[:, t].expand(len(cands), -1), states.z[:, t].expand(len(cands), -1, -1))
        nxt, _ = m.img_step(s, cands)
        ref = m.calibrated_probs(m.decode(nxt, soft))
        assert torch.allclose(torch.from_numpy(got), ref, atol=2e-6)
        one = State(states.h[:, t], states.z[:, t])
        nxt1, _ = m.img_step(one, act[:, t])
        ref1 = m.calibrated_probs(m.decode(nxt1, skip[:, t + 1]))
    assert np.allclose(p.predict(act[0, t : t + 1].numpy()), ref1.numpy(), atol=2e-6)
    p.reset()
    p.observe(obs[0, 0].numpy())
    assert p._memory is not None and torch.equal(p._memory[0][0], obs[0, 0].long())
