"""The navigation agent: a GRU over the frozen visual feature, the goal and the previous action.

The paper's ObjectNav pipeline (DD-PPO's baseline, Table 5): the concatenation of the visual feature, the goal
encoding and an embedding of the previous action feeds a GRU; a linear layer maps its state to action logits.
Goals are an object category (a learnt embedding over the training set's categories) or, for R2R, an
instruction encoded by a small trainable text encoder: a word vocabulary built from the training
instructions, word embeddings, then the last state of a GRU (or their mean), as VLN-CE's Seq2Seq agent
encodes instructions (with a GRU in place of its LSTM).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict

import torch
from torch import nn

from ego2map.config import from_dict
from ego2map.nav.config import PolicyConfig

PAD, UNK = "<pad>", "<unk>"
N_ACTIONS = 4
START = N_ACTIONS  # the "previous action" of an episode's first step
_WORD = re.compile(r"[a-z0-9]+(?:'[a-z]+)?")


def tokenize(text: str) -> list[str]:
    """Lower-case words and numbers of ``text`` (punctuation dropped)."""
    return _WORD.findall(text.lower())


class Vocabulary:
    """Words (or category ids as strings) to indices; index 0 pads, index 1 is every unseen item."""

    def __init__(self, items: Sequence[str]) -> None:
        self.items = [PAD, UNK, *items]
        self.index = {w: i for i, w in enumerate(self.items)}

    @classmethod
    def build(cls, texts: Sequence[str]) -> Vocabulary:
        """The words of ``texts``, most frequent first (ties alphabetical, so the order is deterministic)."""
        counts = Counter(w for t in texts for w in tokenize(t))
        return cls([w for w, _ in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))])

    def __len__(self) -> int:
        return len(self.items)

    def encode(self, words: Sequence[str], max_len: int | None = None) -> list[int]:
        ids = [self.index.get(w, 1) for w in words]
        return ids[:max_len] if max_len else ids


class GoalEncoder(nn.Module):
    """Goals to (B, goal_dim) vectors: category embeddings, or instructions through a word-level encoder.

    ``kind`` is ``objectnav`` (goals are category ids) or ``r2r`` (instructions). The vocabulary is part of
    the module's state (`state`), so a saved policy reads goals exactly as it was trained on them.
    """

    def __init__(self, kind: str, vocab: Vocabulary, cfg: PolicyConfig) -> None:
        super().__init__()
        self.kind, self.vocab, self.cfg = kind, vocab, cfg
        if kind == "objectnav":
            self.embed = nn.Embedding(len(vocab), cfg.goal_dim)
        else:
            self.embed = nn.Embedding(len(vocab), cfg.word_dim, padding_idx=0)
            self.rnn = nn.GRU(cfg.word_dim, cfg.goal_dim, batch_first=True) if cfg.text_encoder == "gru" else None
            self.out = None if self.rnn is not None else nn.Linear(cfg.word_dim, cfg.goal_dim)

    @classmethod
    def for_episodes(cls, kind: str, episodes: Sequence, cfg: PolicyConfig) -> GoalEncoder:
        """A goal encoder whose vocabulary covers the (training) ``episodes``' goals."""
        if kind == "objectnav":
            vocab = Vocabulary(sorted({str(e.object_category) for e in episodes}, key=int))
        else:
            vocab = Vocabulary.build([e.instruction or "" for e in episodes])
        return cls(kind, vocab, cfg)

    def goal_ids(self, episodes: Sequence) -> torch.Tensor:
        """(B,) category indices or (B, L) padded word ids of ``episodes``' goals."""
        if self.kind == "objectnav":
            return torch.tensor([self.vocab.index.get(str(e.object_category), 1) for e in episodes])
        rows = [self.vocab.encode(tokenize(e.instruction or ""), self.cfg.max_tokens) or [1] for e in episodes]
        ids = torch.zeros(len(rows), max(map(len, rows)), dtype=torch.long)
        for i, row in enumerate(rows):
            ids[i, :len(row)] = torch.tensor(row)
        return ids

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        """(B, goal_dim) goal vectors of the ids `goal_ids` returns."""
        if self.kind == "objectnav":
            return self.embed(ids)
        words = self.embed(ids)
        lengths = (ids != 0).sum(1).clamp(min=1)
        if self.rnn is None:
            mean = words.sum(1) / lengths[:, None]
            return torch.tanh(self.out(mean))
        packed = nn.utils.rnn.pack_padded_sequence(words, lengths.cpu(), batch_first=True, enforce_sorted=False)
        return self.rnn(packed)[1][0]


class NavPolicy(nn.Module):
    """logits_t = Linear(GRU([ReLU(W·LN(f_t)); g; e(a_{t-1})], h_{t-1})) over the four discrete actions.

    ``forward`` runs whole (padded) episodes for training; ``step`` advances a batch of episodes by one step
    for online rollouts. Both give the same logits for the same inputs. `state_dict` plus `describe` is all
    it takes to rebuild one (`from_description`).
    """

    def __init__(self, feature_dim: int, goal: GoalEncoder, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg, self.goal, self.feature_dim = cfg, goal, feature_dim
        # LayerNorm first: encoders differ in feature scale, and the comparison should not hinge on it.
        self.visual = nn.Sequential(nn.LayerNorm(feature_dim), nn.Dropout(cfg.dropout),
                                    nn.Linear(feature_dim, cfg.visual_dim), nn.ReLU())
        self.prev_action = nn.Embedding(N_ACTIONS + 1, cfg.action_dim)
        self.rnn = nn.GRU(cfg.visual_dim + cfg.goal_dim + cfg.action_dim, cfg.hidden, batch_first=True)
        self.head = nn.Linear(cfg.hidden, N_ACTIONS)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, self.cfg.hidden)

    def forward(self, features: torch.Tensor, prev_actions: torch.Tensor, goal: torch.Tensor,
                state: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, 4) logits and the final state of episodes' features (B, T, D), previous actions (B, T) and
        goal vectors (B, goal_dim) (``policy.goal(ids)``)."""
        goal = goal[:, None].expand(-1, features.shape[1], -1)
        x = torch.cat([self.visual(features), goal, self.prev_action(prev_actions)], dim=-1)
        out, state = self.rnn(x, state)
        return self.head(out), state

    def step(self, features: torch.Tensor, prev_actions: torch.Tensor, goal: torch.Tensor,
             state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 4) logits and the next state for one step of B episodes (features (B, D), actions (B,))."""
        logits, state = self.forward(features[:, None], prev_actions[:, None], goal, state)
        return logits[:, 0], state

    def describe(self) -> dict:
        """What `from_description` needs besides the weights: sizes, goal kind, vocabulary, settings."""
        return {"feature_dim": self.feature_dim, "kind": self.goal.kind, "vocab": self.goal.vocab.items[2:],
                "policy": asdict(self.cfg)}

    @classmethod
    def from_description(cls, info: dict) -> NavPolicy:
        """An untrained policy shaped as `describe` said (load the weights into it)."""
        cfg = from_dict(PolicyConfig, info["policy"], "policy description")
        return cls(info["feature_dim"], GoalEncoder(info["kind"], Vocabulary(info["vocab"]), cfg), cfg)
