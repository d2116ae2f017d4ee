"""ONNX export: names, shapes, dtypes, dynamic axes, and onnxruntime == torch within 1e-4."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import torch

import export
from network import SIZES, Net


def perturbed(size):
    torch.manual_seed(3)
    net = Net(SIZES[size])
    with torch.no_grad():  # larger weights than the init, so the outputs are not near-constant
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return net.eval()


def test_export_contract_and_numerics(tmp_path):
    info = export.export(perturbed("small"), tmp_path / "m", "test-small")
    assert all(v <= 1e-4 for v in info["check_max_abs_diff"].values())
    E = info["encoding_dim"]
    assert E == 4 + 2 * 64
    enc = ort.InferenceSession(str(tmp_path / "m" / "encoder.onnx"), providers=["CPUExecutionProvider"])
    act = ort.InferenceSession(str(tmp_path / "m" / "actor.onnx"), providers=["CPUExecutionProvider"])
    sig = lambda xs: [(x.name, x.shape, x.type) for x in xs]  # noqa: E731
    assert sig(enc.get_inputs()) == [("features", ["batch", 1167], "tensor(float)")]
    assert sig(enc.get_outputs()) == [("message", ["batch", 32], "tensor(float)"),
                                      ("link_prob", ["batch", 32], "tensor(float)"),
                                      ("encoding", ["batch", E], "tensor(float)")]
    assert sig(act.get_inputs()) == [("encoding", ["batch", E], "tensor(float)"),
                                     ("nbr_features", ["batch", "k", 7], "tensor(float)"),
                                     ("messages", ["batch", "k", 32], "tensor(float)"),
                                     ("msg_mask", ["batch", "k"], "tensor(float)")]
    assert sig(act.get_outputs()) == [("logits", ["batch", 27], "tensor(float)")]
    m = onnx.load(str(tmp_path / "m" / "encoder.onnx"))
    assert m.opset_import[0].version == 17
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["murmur.encoding_dim"] == str(E) and meta["murmur.link_threshold"] == "0.5"
    card = (tmp_path / "m" / "MODEL.md").read_text()
    for name in ("features", "message", "link_prob", "encoding", "nbr_features", "messages", "msg_mask", "logits"):
        assert f"`{name}`" in card
    assert json.loads((tmp_path / "m" / "model.json").read_text())["contract"] == export.CONTRACT
    # link_prob is exactly 0 on padding slots; batch 1 works
    flat = export.sample_features()[:1]
    _, lp, _ = enc.run(None, {"features": flat})
    n = int(flat[0, 235:267].sum())
    assert np.all(lp[0, n:] == 0) and np.all(lp[0, :n] > 0)


def test_paper_size_exports(tmp_path):
    info = export.export(perturbed("paper"), tmp_path / "p", "test-paper")
    assert info["encoding_dim"] == 4 + 2 * 128
    assert all(v <= 1e-4 for v in info["check_max_abs_diff"].values())


def test_link_threshold_reaches_metadata_card_and_json(tmp_path):
    export.export(perturbed("small"), tmp_path / "t", "test-thr", link_threshold=0.3)
    for g in ("encoder.onnx", "actor.onnx"):
        meta = {p.key: p.value for p in onnx.load(str(tmp_path / "t" / g)).metadata_props}
        assert meta["murmur.link_threshold"] == "0.3"
    assert json.loads((tmp_path / "t" / "model.json").read_text())["link_threshold"] == 0.3
    assert "`link_prob[k] > 0.3`" in (tmp_path / "t" / "MODEL.md").read_text()


def test_link_threshold_outside_unit_interval_is_refused(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="link_threshold = 1.0"):
        export.export(perturbed("small"), tmp_path / "bad", "test-bad", link_threshold=1.0)


def test_shield_margin_reaches_the_encoder_metadata_card_and_json(tmp_path):
    export.export(perturbed("small"), tmp_path / "s", "test-shield", shield_margin=0.05)
    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "s" / "encoder.onnx")).metadata_props}
    assert meta["murmur.shield_margin"] == "0.05"
    assert json.loads((tmp_path / "s" / "model.json").read_text())["shield_margin"] == 0.05
    card = (tmp_path / "s" / "MODEL.md").read_text()
    assert "`murmur.shield_margin=0.05`" in card and "shield::choose(&obs, &logits, 0.05)" in card
    # without one: no key (the Rust loader then runs the bare argmax) and no shield in the card
    export.export(perturbed("small"), tmp_path / "n", "test-noshield")
    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "n" / "encoder.onnx")).metadata_props}
    assert "murmur.shield_margin" not in meta
    assert json.loads((tmp_path / "n" / "model.json").read_text())["shield_margin"] is None
    card = (tmp_path / "n" / "MODEL.md").read_text()
    assert "murmur.shield_margin" not in card and "collision shield" not in card
    assert "ACTIONS[argmax(logits)]" in card


def onnx_meta(path):
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_the_action_choice_reaches_the_encoder_metadata_card_and_json(tmp_path):
    import pytest

    export.export(perturbed("small"), tmp_path / "d", "test-drawn", shield_margin=0.05, action="sample")
    meta = onnx_meta(tmp_path / "d" / "encoder.onnx")
    assert meta["murmur.action"] == "sample"
    assert json.loads((tmp_path / "d" / "model.json").read_text())["action"] == "sample"
    card = (tmp_path / "d" / "MODEL.md").read_text()
    assert "`murmur.action=sample`" in card and "**draws** the move" in card
    assert "sample(logits, draw(id, t))" in card
    export.export(perturbed("small"), tmp_path / "g", "test-greedy")
    assert onnx_meta(tmp_path / "g" / "encoder.onnx")["murmur.action"] == "argmax"
    assert "deterministic deployment takes argmax" in (tmp_path / "g" / "MODEL.md").read_text()
    with pytest.raises(ValueError, match="action = 'mode'"):
        export.export(perturbed("small"), tmp_path / "x", "test-bad", action="mode")


def test_the_link_choice_reaches_the_encoder_metadata_card_and_json(tmp_path):
    import pytest

    export.export(perturbed("small"), tmp_path / "d", "test-links", links="sample")
    assert onnx_meta(tmp_path / "d" / "encoder.onnx")["murmur.links"] == "sample"
    assert json.loads((tmp_path / "d" / "model.json").read_text())["links"] == "sample"
    assert "`murmur.links=sample`" in (tmp_path / "d" / "MODEL.md").read_text()
    export.export(perturbed("small"), tmp_path / "t", "test-threshold")
    assert onnx_meta(tmp_path / "t" / "encoder.onnx")["murmur.links"] == "threshold"
    with pytest.raises(ValueError, match="links = 'all'"):
        export.export(perturbed("small"), tmp_path / "x", "test-bad", links="all")


def test_shield_margins_outside_zero_to_one_metre_are_refused(tmp_path):
    import pytest

    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="shield_margin = "):
            export.export(perturbed("small"), tmp_path / "bad", "test-bad", shield_margin=bad)
    with pytest.raises(SystemExit, match="--shield-margin: shield_margin = 2.0"):
        export.main(["--untrained", "small", "--out", str(tmp_path / "cli"), "--shield-margin", "2"])


def test_card_only_rewrites_the_card_of_the_exported_graphs_and_refuses_others(tmp_path, capsys):
    import pytest

    out = tmp_path / "c"
    export.export(perturbed("small"), out, "test-card", link_threshold=0.3)
    graphs = {g: (out / g).read_bytes() for g in ("encoder.onnx", "actor.onnx")}
    (tmp_path / "eval.md").write_text("| row | SR |\n|---|---|\n| circle | 0.97 |\n")
    export.main(["--out", str(out), "--card-only", "--evaluation", str(tmp_path / "eval.md")])
    card = (out / "MODEL.md").read_text()
    assert "## Evaluation\n\n| row | SR |" in card and "`link_prob[k] > 0.3`" in card
    assert {g: (out / g).read_bytes() for g in graphs} == graphs
    # another graph in the directory: the card would describe weights it was not evaluated on
    (out / "actor.onnx").write_bytes(graphs["actor.onnx"] + b"\0")
    with pytest.raises(SystemExit, match="actor.onnx: sha256 .* not the exported graph"):
        export.main(["--out", str(out), "--card-only"])
    with pytest.raises(SystemExit, match="--card-only: --link-threshold"):
        export.main(["--out", str(out), "--card-only", "--link-threshold", "0.5"])


def test_the_card_of_a_ppo_fine_tune_names_both_phases(tmp_path):
    """A PPO fork of a DAgger checkpoint is described as DAgger then PPO, with the agent-steps
    and hours each phase added (the counters continue across the fork)."""
    dagger = dict(state=dict(update=350, global_step=2_000_000, wall=0.9 * 3600),
                  args=dict(run_name="dagger", buffer_iters=40, beta0=1.0, beta_decay=0.98, link_cost=0.02,
                            groups="4:free+sparse;50:crossing"))
    torch.save(dagger, tmp_path / "parent.pt")
    ppo = dict(state=dict(update=500, global_step=3_500_000, wall=4.4 * 3600, parent=str(tmp_path / "parent.pt")),
               args=dict(run_name="rl3", groups="8:free+crossing;50:crossing", kl_coef=1.0, kl_steps=1.5e6,
                         critic_warmup=10, lr=1e-4, ent_coef=0.001, rollout=64, epochs=4, channels=""))
    phases = export.lineage(tmp_path / "latest.pt", ppo)
    assert [(p["method"], p["run"], p["steps_added"]) for p in phases] == [
        ("DAgger (imitate.py)", "dagger", 2_000_000), ("PPO (train.py)", "rl3", 1_500_000)]
    assert abs(phases[1]["hours_added"] - 3.5) < 1e-9
    text = export.training_section(dict(args=ppo["args"], lineage=phases))
    assert text.startswith("## Training: DAgger warm start")
    assert "| 2 | PPO (train.py) | `rl3` | 500 | 1,500,000 | 3.5 |" in text
    assert "8 agents on free / crossing; 50 agents on crossing" in text
    assert export.where_trained(dict(args=ppo["args"], stage=0, agents=2)) == "groups of 8-50 agents"
    assert export.where_trained(dict(args=dict(stage_agents="2,4,8"), stage=1, agents=4)) == "curriculum stage 1 (4 agents)"
    # a DAgger checkpoint alone, and a parent file that is gone: one phase each
    assert export.training_section(dict(args=dagger["args"])).startswith("## Training (models/train/imitate.py)")
    (tmp_path / "parent.pt").unlink()
    assert len(export.lineage(tmp_path / "latest.pt", ppo)) == 1


def test_a_checkpoint_that_records_its_ancestry_names_every_phase_where_the_parents_are_gone(tmp_path):
    """The committed checkpoint of a shipped model is a fork whose parents lived in another
    machine's cache: `record_ancestry` writes its phases into it, and `lineage` reads them where
    the parent file is gone, so a fork of it made on a fresh clone still lists DAgger, PPO, PPO."""
    dagger = dict(state=dict(update=350, global_step=2_000_000, wall=0.9 * 3600), args=dict(run_name="dagger", buffer_iters=40))
    torch.save(dagger, tmp_path / "dagger.pt")
    rl = dict(state=dict(update=452, global_step=3_000_000, wall=3.9 * 3600, parent=str(tmp_path / "dagger.pt")),
              args=dict(run_name="rl3"))
    torch.save(rl, tmp_path / "shipped.pt")
    assert [ph["run"] for ph in export.record_ancestry(tmp_path / "shipped.pt")] == ["dagger"]
    (tmp_path / "dagger.pt").unlink()  # a fresh clone: only the committed checkpoint is left
    shipped = torch.load(tmp_path / "shipped.pt", weights_only=False)
    fork = dict(state=dict(update=600, global_step=4_600_000, wall=4.9 * 3600, parent=str(tmp_path / "shipped.pt"),
                           ancestry=[]), args=dict(run_name="rl9"))
    phases = export.lineage(tmp_path / "fork.pt", fork)
    assert [(p["method"], p["run"], p["steps_added"]) for p in phases] == [
        ("DAgger (imitate.py)", "dagger", 2_000_000), ("PPO (train.py)", "rl3", 1_000_000),
        ("PPO (train.py)", "rl9", 1_600_000)]
    assert export.ancestry(tmp_path / "shipped.pt", shipped) == shipped["state"]["ancestry"]  # idempotent
    # without the record, the same file gone leaves the phases the files still show
    (tmp_path / "shipped.pt").unlink()
    assert [p["run"] for p in export.lineage(tmp_path / "fork.pt", fork)] == ["rl9"]
    fork["state"]["ancestry"] = export.recorded(phases[:2])
    assert [p["steps_added"] for p in export.lineage(tmp_path / "fork.pt", fork)] == [2_000_000, 1_000_000, 1_600_000]


def test_the_card_names_reward_weights_apart_from_the_paper_and_a_constant_kl():
    assert export.reward_weights({}) == ""
    assert export.reward_weights(dict(proximity_scale=1.0, action_scale=1.0)) == ""
    assert export.reward_weights(dict(proximity_scale=0.05, collision_scale=3.0)) == (
        "; weighted apart from the paper: r_prox × 0.05, r_coll × 3 (`RewardWeights` says why)")
    assert export.reward_weights(dict(action_scale=8.0, detour_scale=0.0)) == (
        "; weighted apart from the paper: r_a × 8 (`RewardWeights` says why)")
    assert export.reward_weights(dict(comm_scale=0.1)) == (
        "; weighted apart from the paper: r_c × 0.1 (`RewardWeights` says why)")
    assert export.reward_weights(dict(detour_scale=2.0)) == (
        "; weighted apart from the paper: a detour cost × 2 (not in eq. (6)) (`RewardWeights` says why)")
    assert export.kl_schedule(dict(kl_steps=1e12, total_steps=5e7)) == "constant"
    assert export.kl_schedule(dict(kl_steps=1.5e6, total_steps=5e7)) == "decaying linearly to 0 over 1,500,000 agent-steps"


def test_the_card_says_when_a_phase_trained_behind_the_shield():
    assert export.shield_training({}) == ""
    assert export.shield_training(dict(shield_margin=-1.0, shield_penalty=0.0)) == ""
    bare = export.shield_training(dict(shield_margin=0.05, shield_penalty=0.0))
    assert "behind the collision shield** (margin 0.05 m" in bare and "cost" not in bare
    paid = export.shield_training(dict(shield_margin=0.05, shield_penalty=0.1))
    assert "a replaced move cost 0.1" in paid


def test_the_dagger_paragraph_names_the_teacher_and_how_each_side_moved():
    plain = export.dagger_section(dict(buffer_iters=8, link_cost=0.01))
    assert "published GA3C-CADRL checkpoint" in plain
    assert "executes the\nteacher's action with" in plain and "else\nits own argmax;" in plain
    drawn = export.dagger_section(dict(teacher="teacher-cw", teacher_act="sample", student_act="sample",
                                       shield_margin=0.05, buffer_iters=8, link_cost=0.01))
    assert "`--policy teacher-cw`" in drawn
    assert "teacher's move drawn from its distribution" in drawn
    assert "its own move drawn from its softmax (both behind the collision shield, margin 0.05 m)" in drawn
