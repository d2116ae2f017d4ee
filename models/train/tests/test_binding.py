"""The Rust binding: determinism, and features / neighbour rows / rewards equal to what
murmur_world + murmur_agent compute on their own (the `murmur-features` reference binary)."""

import json
import subprocess

import numpy as np
import pytest

import murmur_sim

SCEN = ["free", "intersection", "narrow", "sparse"]


def rollout(seed, ticks=150, n_envs=4, agents=3, max_ticks=60):
    env = murmur_sim.BatchEnv(SCEN, n_envs=n_envs, agents=agents, seed=seed, max_ticks=max_ticks)
    rng = np.random.default_rng(123)
    o = env.reset()
    frames = [o]
    for _ in range(ticks):
        a = rng.integers(0, 27, env.n_rows)
        l = rng.integers(0, 4, env.n_rows).clip(max=o["nbr_count"])
        o = env.step(a.astype(np.int64), l.astype(np.int64))
        frames.append(o)
    return frames, env.pop_episodes()


def test_constants_match_the_rust_layout():
    assert murmur_sim.FLAT_LEN == 1167
    assert (murmur_sim.FLAT_EGO, murmur_sim.FLAT_EGO_TOKEN, murmur_sim.FLAT_NEIGHBORS, murmur_sim.FLAT_MASK,
            murmur_sim.FLAT_OCCUPANCY) == (0, 4, 11, 235, 267)
    assert murmur_sim.NUM_ACTIONS == 27 and murmur_sim.MSG_DIM == 32 and murmur_sim.MAX_NEIGHBORS == 32
    assert murmur_sim.ACTIONS[22] == (1.0, 0.0) and murmur_sim.ACTIONS[4] == (0.0, 0.0)
    assert murmur_sim.REWARD_TERMS[-1] == "total"


def test_same_seed_gives_identical_arrays():
    f1, e1 = rollout(5)
    f2, e2 = rollout(5)
    assert len(e1) > 4  # max_ticks 60 over 150 ticks: every environment restarted
    for a, b in zip(f1, f2):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert json.dumps(e1, default=str) == json.dumps(e2, default=str)
    f3, _ = rollout(6, ticks=3)
    assert not np.array_equal(f1[0]["features"], f3[0]["features"])


def test_step_outputs_are_consistent():
    frames, eps = rollout(2, ticks=80)
    for o in frames[1:]:
        n = o["reward"].shape[0]
        assert o["features"].shape == (n, 1167) and o["features"].dtype == np.float32
        assert o["nbr_rows"].dtype == np.int64 and o["terms"].shape == (n, len(murmur_sim.REWARD_TERMS))
        t = o["terms"]
        collided = o["acted"] & (o["outcome"] == 2)
        expected = np.where(collided, t[:, 2], t[:, [0, 1, 3, 4, 5, 6]].sum(1))
        np.testing.assert_allclose(expected, t[:, 7], atol=1e-6)
        assert np.all(o["reward"] == o["terms"][:, 7])
        assert np.all(o["reward"][~o["acted"]] == 0)
        mask = o["features"][:, 235:267]
        assert np.array_equal(mask.sum(1).astype(int), o["nbr_count"])
        assert np.array_equal((o["nbr_rows"] >= 0).sum(1), o["nbr_count"])
        # a neighbour is always in the same environment, never the row itself
        rows = np.arange(n)
        a = 3
        env_of = rows // a
        for r in rows:
            nb = o["nbr_rows"][r][o["nbr_rows"][r] >= 0]
            assert np.all(nb // a == env_of[r]) and r not in nb
        for e in np.flatnonzero(o["env_reset"]):
            assert np.all(o["tick"][e * a:(e + 1) * a] == 0)
        assert o["final_features"].shape == (o["final_rows"].size, 1167)
    assert {e["scenario"] for e in eps} == set(SCEN)


def test_errors_are_value_errors():
    env = murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([27, 0]), np.array([0, 0]))
    with pytest.raises(ValueError, match="links"):
        env.step(np.array([0, 0]), np.array([5, 0]))
    with pytest.raises(ValueError, match="unknown scenario"):
        murmur_sim.BatchEnv(["nowhere"], n_envs=1, agents=2)


def test_a_shield_margin_replaces_only_unsafe_moves_and_says_so():
    """Without a margin the world applies the given moves; with one, a move that closes within
    the margin of a neighbour is replaced (`executed`, `shield_overrode`), the rest stand, and
    the policy's scores are required."""
    a = np.full(64, 22, dtype=np.int64)  # full speed straight on, 4 x 16 agents
    scores = np.zeros((64, 27), dtype=np.float32)
    scores[:, 22] = 1.0
    bare = murmur_sim.BatchEnv(["circle"], n_envs=4, agents=16, seed=3)
    shielded = murmur_sim.BatchEnv(["circle"], n_envs=4, agents=16, seed=3, shield_margin=0.05)
    overrides = collided = bare_collided = 0
    for _ in range(60):
        o = bare.step(a, np.zeros(64, dtype=np.int64))
        assert np.array_equal(o["executed"][o["acted"]], a[o["acted"]]) and not o["shield_overrode"].any()
        bare_collided += int((o["acted"] & (o["outcome"] == 2)).sum())
        s = shielded.step(a, np.zeros(64, dtype=np.int64), scores)
        assert np.array_equal(s["shield_overrode"], s["executed"] != a)
        overrides += int(s["shield_overrode"].sum())
        collided += int((s["acted"] & (s["outcome"] == 2)).sum())
    assert overrides > 0
    # 16 agents all driving at the centre of their circle: the bare batch loses agents there.
    assert bare_collided > collided, (bare_collided, collided)
    with pytest.raises(ValueError, match="scores"):
        shielded.step(a, np.zeros(64, dtype=np.int64))
    with pytest.raises(ValueError, match="shield margin = 2"):
        murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, shield_margin=2.0)


def test_the_detour_cost_prices_circling_and_leaves_eq6_alone():
    """Two agents circling (full speed, turning every tick) waste most of every move: with a
    `detour_scale` their detour terms add up to a cost, and eq. (6)'s own terms are those of a
    batch without it (the exact sum, -w * 0.25 * (path ratio - 1), is murmur_world's test)."""
    w, n, ticks = 2.0, 2, 40
    a = np.full(n, 26, dtype=np.int64)
    paper = murmur_sim.BatchEnv(["free"], n_envs=1, agents=n, seed=4, max_ticks=ticks)
    priced = murmur_sim.BatchEnv(["free"], n_envs=1, agents=n, seed=4, max_ticks=ticks, detour_scale=w)
    d = murmur_sim.REWARD_TERMS.index("detour")
    cost = np.zeros(n)
    for _ in range(ticks - 1):
        p = paper.step(a, np.zeros(n, dtype=np.int64))
        q = priced.step(a, np.zeros(n, dtype=np.int64))
        assert np.all(p["terms"][:, d] == 0)
        np.testing.assert_array_equal(np.delete(p["terms"], [d, d + 1], 1), np.delete(q["terms"], [d, d + 1], 1))
        cost += q["terms"][:, d]
    assert np.all(cost < -0.01), cost
    with pytest.raises(ValueError, match="detour_scale = -1"):
        murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, detour_scale=-1.0)


def test_subgoals_change_what_robots_see_and_progress_not_the_physics():
    """On the narrow map a goal across the wall is shown along the route, so the features (in
    the goal-aligned ego frame) change, and progress is measured along the route; the world's
    physics (every row's outcome under the same moves) stays the same."""
    paper = murmur_sim.BatchEnv(["narrow"], n_envs=1, agents=4, seed=0)
    routed = murmur_sim.BatchEnv(["narrow"], n_envs=1, agents=4, seed=0, subgoals=True)
    p, q = paper.reset(), routed.reset()
    assert p["features"].shape == q["features"].shape
    assert not np.array_equal(p["features"], q["features"])
    a, links = np.full(4, 22, dtype=np.int64), np.zeros(4, dtype=np.int64)
    progress = murmur_sim.REWARD_TERMS.index("progress")
    differs = False
    for _ in range(5):
        p, q = paper.step(a, links), routed.step(a, links)
        np.testing.assert_array_equal(p["outcome"], q["outcome"])
        differs |= not np.allclose(p["terms"][:, progress], q["terms"][:, progress])
    assert differs


def test_features_equal_rust_reference_over_an_episode(tmp_path, features_bin):
    """Environment e of a batch runs scenario SCEN[e] with seed `seed + e`: the reference binary
    steps the same episode with murmur_world directly and writes murmur_agent's features."""
    n_envs, agents, seed, ticks = 4, 4, 40, 50
    env = murmur_sim.BatchEnv(SCEN, n_envs=n_envs, agents=agents, seed=seed)
    rng = np.random.default_rng(9)
    o = env.reset()
    feats, nbrs, rews, acts, lnks = [o["features"]], [o["nbr_rows"]], [], [], []
    for _ in range(ticks):
        a = rng.integers(0, 27, env.n_rows)
        l = rng.integers(0, 3, env.n_rows).clip(max=o["nbr_count"])
        o = env.step(a.astype(np.int64), l.astype(np.int64))
        assert not o["env_reset"].any()
        acts.append(a), lnks.append(l), feats.append(o["features"]), nbrs.append(o["nbr_rows"]), rews.append(o["reward"])
    acts, lnks = np.array(acts).reshape(ticks, n_envs, agents), np.array(lnks).reshape(ticks, n_envs, agents)
    feats = np.array(feats).reshape(ticks + 1, n_envs, agents, 1167)
    nbrs = np.array(nbrs).reshape(ticks + 1, n_envs, agents, 32)
    rews = np.array(rews).reshape(ticks, n_envs, agents)
    for e, scen in enumerate(SCEN):
        ap, lp, prefix = tmp_path / f"a{e}", tmp_path / f"l{e}", tmp_path / f"out{e}"
        acts[:, e].astype("<i8").tofile(ap)
        lnks[:, e].astype("<i8").tofile(lp)
        r = subprocess.run([str(features_bin), "scenario", scen, str(agents), str(seed + e), str(ticks), str(ap),
                            str(lp), str(prefix)], capture_output=True, text=True, check=True)
        done = int(r.stdout)
        assert done == ticks
        ref_f = np.fromfile(f"{prefix}.features", "<f4").reshape(done + 1, agents, 1167)
        ref_n = np.fromfile(f"{prefix}.nbr", "<i8").reshape(done + 1, agents, 32)
        ref_r = np.fromfile(f"{prefix}.reward", "<f4").reshape(done, agents)
        np.testing.assert_array_equal(feats[:, e], ref_f, err_msg=f"features of {scen}")
        # binding: row index = e * agents + neighbour id; reference: neighbour id
        np.testing.assert_array_equal(np.where(nbrs[:, e] >= 0, nbrs[:, e] - e * agents, -1), ref_n)
        np.testing.assert_array_equal(rews[:, e], ref_r, err_msg=f"rewards of {scen}")
        assert np.any(ref_f[:, :, 267:] > 0) or scen == "free"  # obstacles were seen


def test_hand_made_observation_equals_rust_reference(tmp_path, features_bin):
    occ = np.zeros(900, dtype=np.uint8)
    occ[[0, 31, 450, 451, 899]] = 1
    ego = dict(position=[1.0, 2.0], velocity=[0.0, 1.0], goal=[1.0, 5.0], heading=1.5707964, radius=0.5, v_pref=1.0,
               initial_goal_distance=3.0)
    nbrs = [dict(id=9, position=[3.0, 2.0], velocity=[0.0, -1.0], radius=0.4),
            dict(id=4, position=[-1.5, 4.25], velocity=[0.3, 0.2], radius=0.25)]
    js = tmp_path / "obs.json"
    js.write_text(json.dumps(dict(ego=ego, neighbors=nbrs, occupancy=occ.tolist(), tick=7, agent_id=2)))
    subprocess.run([str(features_bin), "observation", str(js), str(tmp_path / "f")], check=True)
    ref = np.fromfile(tmp_path / "f", "<f4")
    flat, ids = murmur_sim.features_from_observation(
        ego["position"], ego["velocity"], ego["goal"], ego["heading"], ego["radius"], ego["v_pref"],
        ego["initial_goal_distance"],
        [(n["id"], *n["position"], *n["velocity"], n["radius"]) for n in nbrs], occ, tick=7, agent_id=2)
    np.testing.assert_array_equal(flat, ref)
    assert list(ids) == [9, 4]
    # The worked example of agent/src/features.rs: ego [3, 1, 0, 0.5], neighbour 9 at (0, -2).
    np.testing.assert_allclose(flat[:4], [3.0, 1.0, 0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(flat[11:18], [0.0, -2.0, -1.0, 0.0, 0.4, 1.1, 0.9], atol=1e-6)
    assert flat[267] == 1.0 and flat[235:237].tolist() == [1.0, 1.0]


def test_teacher_targets_are_distributions_whose_argmax_is_the_label():
    # Crowds (GA3C-CADRL's softmax) and obstacle maps (ORCA, one-hot) in one batch.
    env = murmur_sim.BatchEnv(["crossing", "narrow"], n_envs=2, agents=6, seed=11, max_ticks=40)
    env.reset()
    saw_soft = saw_hard = False
    for _ in range(30):
        t = env.teacher_targets()
        a = env.teacher_actions()
        assert t.shape == (env.n_rows, 27) and t.dtype == np.float32
        assert np.allclose(t.sum(1), 1.0, atol=1e-5) and (t >= 0).all()
        assert (t.argmax(1) == a).all()
        saw_soft |= bool((t.max(1) < 0.999).any())
        saw_hard |= bool((t.max(1) == 1.0).any())
        env.step(a, np.zeros(env.n_rows, dtype=np.int64))
    assert saw_soft and saw_hard
    # The teacher's options are checked and named.
    fresh = murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, seed=0)
    with pytest.raises(ValueError, match="switch_distance = -1"):
        fresh.teacher_targets(switch_distance=-1.0)


def test_clockwise_teacher_spreads_orcas_command_over_at_most_four_actions():
    # teacher-cw: ORCA everywhere (leaning clockwise in open space), its command as a
    # distribution over the neighbouring speeds x turns; the other teachers' GA3C-CADRL rows
    # give way to it in crowds.
    env = murmur_sim.BatchEnv(["crossing", "narrow"], n_envs=2, agents=6, seed=11, max_ticks=40)
    env.reset()
    saw_spread = False
    for _ in range(30):
        t = env.teacher_targets(teacher="teacher-cw")
        assert np.allclose(t.sum(1), 1.0, atol=1e-5) and (t >= 0).all()
        assert ((t > 0).sum(1) <= 4).all()
        saw_spread |= bool(((t > 0).sum(1) > 1).any())
        env.step(t.argmax(1), np.zeros(env.n_rows, dtype=np.int64))
    assert saw_spread
    # The teacher is named as murmur eval names it; a bad name is refused naming it.
    fresh = murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, seed=0)
    with pytest.raises(ValueError, match='teacher = "orca"'):
        fresh.teacher_targets(teacher="orca")


def test_a_batch_labels_with_the_teacher_each_call_names():
    # A batch kept its first teacher and labelled every later call with it, whatever the call
    # named; now a call naming another one gets that one, as a fresh batch would.
    def batch():
        env = murmur_sim.BatchEnv(["crossing"], n_envs=1, agents=6, seed=4, max_ticks=40)
        env.reset()
        return env
    used = batch()
    cw = used.teacher_targets(teacher="teacher-cw")
    assert ((cw > 0).sum(1) <= 4).all()
    ga3c = used.teacher_targets(teacher="teacher")
    assert np.array_equal(ga3c, batch().teacher_targets(teacher="teacher"))
    assert ((ga3c > 0).sum(1) > 4).any(), "GA3C-CADRL's softmax spreads over its 11 actions"
    assert np.array_equal(used.teacher_targets(teacher="teacher-cw"), cw)


def test_channels_decide_what_each_environment_hears():
    """Environment e hears through channels[e % len]: the ideal one every neighbour, drop:0.5
    about half of them; nothing past the neighbour count; no budget without a bandwidth."""
    env = murmur_sim.BatchEnv(["circle"], n_envs=2, agents=16, seed=3, channels=["ideal", "drop:0.5"])
    heard, seen = np.zeros(2), np.zeros(2)
    o = env.reset()
    for t in range(20):
        for e in range(2):
            rows = slice(e * 16, (e + 1) * 16)
            count, d = o["nbr_count"][rows], o["nbr_delivered"][rows]
            assert not any(d[r, c:].any() for r, c in enumerate(count))
            heard[e] += d.sum()
            seen[e] += count.sum()
        assert np.all(o["link_budget"] == 2**31 - 1)
        o = env.step(np.full(env.n_rows, 22), np.zeros(env.n_rows, dtype=np.int64))
    assert heard[0] == seen[0]
    assert 0.45 < heard[1] / seen[1] < 0.55, heard[1] / seen[1]
    budget = murmur_sim.BatchEnv(["circle"], n_envs=1, agents=4, seed=0, channels=["wifi-indoor"])
    assert np.all(budget.reset()["link_budget"] == 20)
    with pytest.raises(ValueError, match="channels: drop:2: loss = 2"):
        murmur_sim.BatchEnv(["free"], n_envs=1, agents=2, channels=["drop:2"])


def test_the_budget_lets_out_the_first_chosen_links():
    from train import within_budget
    import torch
    links = torch.tensor([[True, False, True, True], [False, True, True, False]])
    got = within_budget(links, torch.tensor([2, 0]))
    assert got.tolist() == [[True, False, True, False], [False, False, False, False]]
