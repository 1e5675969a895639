import pytest
import torch

from ego2map.nav.bc import (
    bc_loss,
    collect_demos,
    dagger,
    inflection_coefficient,
    inflection_weights,
    inflections,
    rollout,
)
from ego2map.nav.benchmark import evaluate, train_policy
from ego2map.nav.config import BCConfig, NavConfig, PolicyConfig
from ego2map.nav.encoders import load_extractor
from ego2map.nav.env import NavTaskConfig
from ego2map.nav.episodes import generate_episodes
from ego2map.nav.policy import START, GoalEncoder, NavPolicy, Vocabulary, tokenize
from navkit import export_untrained


class _Ep:
    def __init__(self, category=None, instruction=None):
        self.object_category, self.instruction = category, instruction


def test_inflection_weighting_matches_a_hand_computation():
    # stop=0 forward=1 left=2 right=3
    a = [2, 2, 1, 1, 1, 3, 1, 0]
    b = [1, 1, 1, 1]
    # Inflections: the first step and every change: a at steps 0, 2, 5, 6, 7 (5 of 8); b at step 0 (1 of 4).
    assert inflections(a).tolist() == [1, 0, 1, 0, 0, 1, 1, 1]
    assert inflections(b).tolist() == [1, 0, 0, 0]
    coefficient = inflection_coefficient([a, b])
    assert coefficient == pytest.approx(12 / 6)  # 12 steps, 6 inflections: 1 / (6 / 12)
    assert inflection_weights(a, coefficient).tolist() == [2, 1, 2, 1, 1, 2, 2, 2]
    assert inflection_weights(b, coefficient).tolist() == [2, 1, 1, 1]


def test_loss_is_the_weighted_mean_per_episode_then_the_mean_over_episodes():
    logits = torch.randn(2, 3, 4)
    labels = torch.tensor([[1, 2, 0], [3, 0, 0]])
    weights = torch.tensor([[2.0, 1.0, 2.0], [2.0, 0.0, 0.0]])  # the second episode has one real step
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 1), labels.flatten(), reduction="none").view(2, 3)
    first = (2 * ce[0, 0] + ce[0, 1] + 2 * ce[0, 2]) / 5
    assert bc_loss(logits, labels, weights) == pytest.approx(float((first + ce[1, 0]) / 2), rel=1e-6)


def test_vocabulary_is_deterministic_and_maps_unseen_words_to_unk():
    texts = ["Walk past the sofa, then stop.", "Turn left at the bed and stop"]
    vocab = Vocabulary.build(texts)
    assert vocab.items[:4] == ["<pad>", "<unk>", "stop", "the"]  # by count, then alphabetically
    assert tokenize("Don't STOP!") == ["don't", "stop"]
    assert vocab.encode(["stop", "kitchen"]) == [2, 1]
    assert Vocabulary.build(list(reversed(texts))).items == vocab.items


@pytest.mark.parametrize("kind, text_encoder", [("objectnav", "gru"), ("r2r", "gru"), ("r2r", "mean")])
def test_stepwise_rollout_gives_the_training_forwards_logits(kind, text_encoder):
    torch.manual_seed(0)
    cfg = PolicyConfig(hidden=16, visual_dim=8, goal_dim=6, action_dim=4, word_dim=5, text_encoder=text_encoder)
    eps = [_Ep(3, "walk to the sofa"), _Ep(5, "turn left then stop at the bed")]
    policy = NavPolicy(12, GoalEncoder.for_episodes(kind, eps, cfg), cfg).eval()
    feats = torch.randn(2, 5, 12)
    prev = torch.tensor([[START, 1, 1, 2, 3], [START, 2, 2, 1, 1]])
    goal = policy.goal(policy.goal.goal_ids(eps))
    whole, _ = policy(feats, prev, goal)
    state = policy.initial_state(2)
    for t in range(5):
        logits, state = policy.step(feats[:, t], prev[:, t], goal, state)
        torch.testing.assert_close(logits, whole[:, t])
    # Goals differ between the episodes, and an unseen category falls back to "unknown".
    assert not torch.allclose(goal[0], goal[1])
    if kind == "objectnav":
        assert policy.goal.goal_ids([_Ep(40)]).tolist() == [1]


def test_policy_rebuilds_from_its_description():
    cfg = PolicyConfig(hidden=16, visual_dim=8, goal_dim=6, action_dim=4, word_dim=5)
    policy = NavPolicy(12, GoalEncoder.for_episodes("r2r", [_Ep(instruction="go to the bed")], cfg), cfg)
    copy = NavPolicy.from_description(policy.describe())
    copy.load_state_dict(policy.state_dict())
    assert copy.goal.vocab.items == policy.goal.vocab.items
    ids = copy.goal.goal_ids([_Ep(instruction="go to the kitchen")])
    torch.testing.assert_close(copy.goal(ids), policy.goal(ids))


@pytest.fixture()
def one_thread():
    """Per-step batches are tiny: one torch thread, as the benchmark runs them (restored afterwards)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    """(extractor, five ObjectNav episodes of a procedural house, task settings, cache folder)."""
    root = tmp_path_factory.mktemp("nav-bc")
    env = NavTaskConfig(image_size=32, max_steps=150)
    episodes = generate_episodes("procedural:1000", "objectnav", 5, 0, env)
    return load_extractor(str(export_untrained(root))), episodes, env, root / "cache"


def test_behaviour_cloning_overfits_five_training_episodes(house, one_thread):
    extractor, episodes, env, cache = house
    cfg = NavConfig(task="objectnav", env=env, policy=PolicyConfig(dropout=0.0), num_envs=5,
                    bc=BCConfig(epochs=150, batch_size=5, lr=3e-3))
    demos = collect_demos(episodes, env, [extractor], cache, num_envs=5, progress=False)[extractor.key]
    assert [d.success for d in demos] == [True] * 5
    policy, log, summary = train_policy(extractor, demos, episodes, cfg, progress=False)
    assert summary["inflection_coefficient"] > 1 and log[-1]["loss"] < log[0]["loss"]
    rows = evaluate(policy, extractor, episodes, cfg, progress=False)
    assert [r["SR"] for r in rows] == [1.0] * 5
    # The agent walked the follower's way: as many actions as the demonstrations took.
    assert [r["steps"] for r in rows] == [len(d.labels) for d in demos]


def test_dagger_labels_the_policys_own_visits_with_the_oracle(house, one_thread):
    extractor, episodes, env, cache = house
    demos = collect_demos(episodes, env, [extractor], cache, num_envs=5, progress=False)[extractor.key]
    cfg = PolicyConfig(hidden=32, visual_dim=16, goal_dim=8, action_dim=8)
    torch.manual_seed(0)
    policy = NavPolicy(extractor.dim, GoalEncoder.for_episodes("objectnav", episodes, cfg), cfg)
    # β = 1: the oracle acts at every step, so the rollout is the demonstration again.
    same = rollout(episodes[:2], env, [extractor], policy=policy, beta=1.0, num_envs=2, record=True)
    assert [t.actions for t in same] == [t.oracle for t in same] == [d.labels.tolist() for d in demos[:2]]
    bc_cfg = BCConfig(dagger_rounds=2, dagger_beta=0.5, dagger_episodes=2, dagger_epochs=1, batch_size=4)
    log = []
    data = dagger(policy, demos, episodes, env, extractor, bc_cfg, coefficient=2.0, seed=0, num_envs=2,
                  progress=False, log=log.append)
    assert len(data) == 5 + 2 + 2 and [row["beta"] for row in log] == [0.5, 0.25]
    for d in data[5:]:
        # The policy's actions were executed (the previous-action input) and the oracle's are the labels.
        assert len(d.prev) == len(d.labels) == len(d.features) and d.prev[0] == START
        assert set(d.labels.tolist()) <= {0, 1, 2, 3}
    assert any(not torch.equal(d.prev[1:], d.labels[:-1]) for d in data[5:])
