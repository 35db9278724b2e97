"""Split rules: every key in `split_by` keeps each of its values inside one split.

The rules, the manifest records which one made the split and what each split is for
(``SplitManifest.purpose``: train fits, val measures fit and picks checkpoints, test measures
generalisation):

- ``default_holdout`` (no split option): test holds out one value of each split-by key —
  by default the one key ``calibration_epoch`` (one held-out calibration epoch), so operators
  and scenes appear in every split; the value is chosen deterministically (the choice that
  keeps the most episodes; ties: the larger test split, then sorted order). Val is a seeded
  ~10 % of the episodes whose split-by values are all train values (it shares them with train:
  it measures fit, not generalisation). With several split-by keys an episode that straddles
  (one held-out value, one kept) is excluded, with the reason.
- ``held_out`` (``--val/--test KEY=VALUE``): an episode goes to test when *every* split-by key
  carries a held-out test value, to val likewise, to train when *none* carries a held-out
  value; an episode that straddles is excluded, with the reason.
- ``splits_file`` (``--splits FILE``): episode -> split as given; a split-by value found in
  two splits is an error naming the key, the value and the episodes.
- ``inherited`` (a child release, e.g. a DAgger round): the parent's split for the parent's
  episodes, every added episode in train; an added episode carrying a value the parent holds
  out for val or test is a leak and an error.
- ``random_80_10_10`` (no split option, no group keys): episodes ordered by a seeded digest.

Besides the group keys, ``init_bin`` (the initial-state bin, an episode attribute) can be
split by: ``--split-by init_bin`` is the placement-extrapolation study.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ilgate.errors import SplitError, UsageError
from ilgate.fsio import loads_json
from ilgate.hashing import digest
from ilgate.release.manifest import EXCLUDED, SPLITS, Exclusion, SplitManifest
from ilgate.release.source import EpisodeInfo, read_episode_table

DEFAULT_KEYS = ("calibration_epoch",)
STRATUM = "operator"  # val is drawn round the operators, so each is in val (unless split by)
SPLITTABLE_ATTRS = ("init_bin",)  # episode attributes that --split-by may name beside the group keys
RANDOM_SEED = 0
VAL_SEED = 0
VAL_FRACTION = 0.10
MAX_CHOICES = 400  # default holdout scores every value combination; beyond this ask for --test

PURPOSE_TRAIN = "fits the weights (and the normalisation statistics)"
PURPOSE_FIT = (
    "measures fit: the val loss curve, early stopping, checkpoint selection and the window "
    "study's weight choice; it shares train's group values, so it says nothing about generalisation"
)
PURPOSE_HELD_VAL = ("measures fit on held-out group values of its own: curves, early stopping, checkpoint "
                    "selection and weight choice")
PURPOSE_TEST = ("measures generalisation to the held-out values (and the gates' held-out calibration bias); "
                "it never chooses anything")


@dataclass(frozen=True)
class SplitRequest:
    split_by: tuple[str, ...] = ()  # empty: the keys named by --val/--test, or DEFAULT_KEYS
    val: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    test: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    splits_file: Path | None = None
    # A child release: the parent's split manifest, whose episodes are this dataset's first ones.
    inherit: SplitManifest | None = None
    inherit_from: str | None = None  # the parent's release id, for the description


Groups = Mapping[int, Mapping[str, str]]


def split_groups(infos: Mapping[int, EpisodeInfo]) -> dict[int, dict[str, str]]:
    """What the rules split on: each episode's group keys plus its splittable attributes."""
    out = {}
    for ep, info in infos.items():
        extra = {k: str(getattr(info, k)) for k in SPLITTABLE_ATTRS if getattr(info, k) is not None}
        out[ep] = {**extra, **info.groups}
    return out


def make_splits(groups: Groups, req: SplitRequest) -> SplitManifest:
    """The split manifest for episodes with these groups (episode index -> key -> value)."""
    known = sorted({k for g in groups.values() for k in g})
    for option, keys in (
        ("--split-by", req.split_by),
        ("--val", tuple(req.val)),
        ("--test", tuple(req.test)),
    ):
        for key in keys:
            if key not in known:
                raise SplitError(f"unknown group key {key!r} in {option}; the episodes carry: "
                                 f"{', '.join(known) or 'no group keys (pass --groups FILE)'}")
    if req.inherit is not None:
        if req.val or req.test or req.splits_file is not None or req.split_by:
            raise UsageError("a child release inherits its parent's split; no split option applies")
        return _inherited(groups, req.inherit, req.inherit_from or "the parent")
    if req.splits_file is not None:
        if req.val or req.test:
            raise UsageError("--splits cannot be combined with --val/--test")
        split_by = list(req.split_by) or [k for k in DEFAULT_KEYS if k in known]
        return _from_file(groups, req.splits_file, split_by)
    if req.val or req.test:
        split_by = list(dict.fromkeys([*req.split_by, *req.test, *req.val]))
        _check_values(groups, split_by, req)
        held = {
            "val": {k: sorted(v) for k, v in req.val.items()},
            "test": {k: sorted(v) for k, v in req.test.items()},
        }
        m = _held_out(groups, split_by, held, "held_out", "")
        text = "; ".join(
            f"{split} holds out " + ", ".join(f"{k}={'|'.join(v)}" for k, v in held[split].items())
            for split in ("test", "val")
            if held[split]
        )
        purpose = {"train": PURPOSE_TRAIN, "val": PURPOSE_HELD_VAL, "test": PURPOSE_TEST}
        return m.model_copy(update={"description": f"--val/--test: {text}; train has none of these values; "
                                                   f"{len(m.excluded)} episode(s) that straddle are excluded",
                                    "purpose": purpose})
    split_by = list(req.split_by) or [k for k in DEFAULT_KEYS if k in known]
    if split_by:
        return _default_holdout(groups, split_by)
    return _random(groups)


# ---- held-out values ----------------------------------------------------------------------
def _check_values(groups: Groups, split_by: Sequence[str], req: SplitRequest) -> None:
    _require_keys(groups, split_by)
    for option, held in (("--val", req.val), ("--test", req.test)):
        for key, values in held.items():
            present = sorted({g[key] for g in groups.values()})
            for value in values:
                if value not in present:
                    raise SplitError(f"{option} {key}={value}: no episode has {key}={value} "
                                     f"(values: {', '.join(present)})")
    for key in set(req.val) & set(req.test):
        both = sorted(set(req.val[key]) & set(req.test[key]))
        if both:
            raise UsageError(f"{key}={both[0]} is held out for both --val and --test")


def _require_keys(groups: Groups, keys: Sequence[str]) -> None:
    for ep in sorted(groups):
        for key in keys:
            if key not in groups[ep]:
                raise SplitError(f"episode {ep} has no {key!r} group; give every episode one "
                                 "(meta/ilgate.json or --groups FILE)")


def _place(values: tuple[str, ...], split_by: Sequence[str], held: dict[str, dict[str, list[str]]]):
    """The split of one combination of split-by values, or (None, reason) when it straddles."""
    where = {key: next((s for s in ("test", "val") if value in held[s].get(key, ())), "train")
             for key, value in zip(split_by, values, strict=True)}
    kinds = set(where.values())
    if len(kinds) == 1:
        return kinds.pop()
    parts = [f"{k}={v} is {'held out for ' + where[k] if where[k] != 'train' else 'kept for train'}"
             for k, v in zip(split_by, values, strict=True)]
    return None, "straddles: " + ", ".join(parts)


def _cells(groups: Groups, split_by: Sequence[str]) -> Counter:
    """How many episodes carry each combination of split-by values."""
    return Counter(tuple(groups[ep][k] for k in split_by) for ep in groups)


def _assign(groups: Groups, split_by: Sequence[str], held: dict[str, dict[str, list[str]]]):
    """episode -> split or (None, reason) under the held-out rule."""
    cache: dict[tuple[str, ...], str | tuple[None, str]] = {}
    out = {}
    for ep in sorted(groups):
        values = tuple(groups[ep][k] for k in split_by)
        if values not in cache:
            cache[values] = _place(values, split_by, held)
        out[ep] = cache[values]
    return out


def _counts(cells: Counter, split_by: Sequence[str], held) -> dict[str, int]:
    counts = {s: 0 for s in (*SPLITS, EXCLUDED)}
    for values, n in cells.items():
        a = _place(values, split_by, held)
        counts[a if isinstance(a, str) else EXCLUDED] += n
    return counts


def _manifest(
    groups: Groups,
    split_by: list[str],
    held,
    assigned,
    rule: str,
    description: str,
    purpose: dict[str, str],
    *,
    val_shares_train: bool = False,
    seed: int | None = None,
) -> SplitManifest:
    episodes: dict[str, list[int]] = {s: sorted(ep for ep, a in assigned.items() if a == s) for s in SPLITS}
    excluded = [Exclusion(episode_index=ep, reason=a[1]) for ep, a in sorted(assigned.items())
                if not isinstance(a, str)]
    _require_nonempty(episodes, split_by, held)
    return SplitManifest(
        rule=rule,
        description=description,
        split_by=split_by,
        held_out=held,
        episodes=episodes,
        group_map=_group_map(groups, split_by, assigned, val_shares_train),
        excluded=excluded,
        purpose=purpose,
        seed=seed,
    )


def _held_out(groups: Groups, split_by: list[str], held, rule: str, description: str) -> SplitManifest:
    return _manifest(groups, split_by, held, _assign(groups, split_by, held), rule, description, {})


def _require_nonempty(episodes: dict[str, list[int]], split_by: Sequence[str], held) -> None:
    for split in ("train", "test"):
        if not episodes[split]:
            if split == "test":
                why = (f"no episode carries a held-out test value on every split-by key "
                       f"({', '.join(split_by)}); test values are declared for "
                       f"{', '.join(held['test']) or 'no key'}")
            else:
                why = "every episode carries a held-out value on some split-by key"
            raise SplitError(f"the {split} split is empty: {why}")


def _group_map(groups: Groups, split_by: Sequence[str], assigned,
               val_shares_train: bool = False) -> dict[str, dict[str, str]]:
    """split-by key -> value -> its split. ``val_shares_train``: val is a sample of train-valued
    episodes (the default rule), so a value val carries maps to train."""
    out: dict[str, dict[str, str]] = {}
    for key in split_by:
        seen: dict[str, set[str]] = {}
        for ep, a in assigned.items():
            where = a if isinstance(a, str) else EXCLUDED
            if val_shares_train and where == "val":
                where = "train"
            seen.setdefault(groups[ep][key], set()).add(where)
        out[key] = {}
        for value, places in sorted(seen.items()):
            real = places - {EXCLUDED}
            if len(real) > 1:  # the rules above make this impossible; keep the invariant explicit
                raise SplitError(f"split leak: {key}={value} is in {', '.join(sorted(real))}")
            out[key][value] = real.pop() if real else EXCLUDED
    return out


# ---- default: hold out one value per key for test, a seeded sample of train for val ---------
def _default_holdout(groups: Groups, split_by: list[str]) -> SplitManifest:
    _require_keys(groups, split_by)
    values = {k: sorted({g[k] for g in groups.values()}) for k in split_by}
    cells = _cells(groups, split_by)
    combos = sorted(cells)  # only combinations some episode carries can fill a split
    if len(combos) > MAX_CHOICES:
        raise SplitError(f"too many value combinations of {', '.join(split_by)} ({len(combos)}) to choose a "
                         "default holdout; pass --test KEY=VALUE")
    sizes = ", ".join(f"{len(v)} {k} value(s)" for k, v in values.items())
    best = None
    for combo in combos:
        held = {"test": {k: [v] for k, v in zip(split_by, combo, strict=True)}, "val": {}}
        c = _counts(cells, split_by, held)
        if c["train"] and c["test"]:
            key = (c["train"] + c["test"], c["test"])
            if best is None or key > best[0]:
                best = (key, combo, held)
    if best is None:
        raise SplitError(
            f"the data is too small for the default split: {len(groups)} episode(s) with {sizes}; "
            f"every choice of one held-out value per key ({', '.join(split_by)}) leaves train or "
            "test empty. Collect more episodes or pass --splits FILE / --test KEY=VALUE"
        )
    _, test_combo, held = best
    assigned = _assign(groups, split_by, held)
    pool = [ep for ep, a in assigned.items() if a == "train"]
    strata = {ep: groups[ep].get(STRATUM, "") for ep in pool} if STRATUM not in split_by else None
    for ep in val_sample(pool, strata=strata):
        assigned[ep] = "val"
    n_val = sum(a == "val" for a in assigned.values())
    n_excluded = sum(not isinstance(a, str) for a in assigned.values())
    test_text = " and ".join(f"{k}={v}" for k, v in zip(split_by, test_combo, strict=True))
    val_text = (
        f"val is {n_val} of the {len(pool)} train-valued episodes (a {VAL_FRACTION:.0%} sample ordered "
        f"by a digest seeded with {VAL_SEED}): it measures fit and picks checkpoints"
        if n_val
        else f"val is empty: {len(pool)} train-valued episode(s) cannot spare one"
    )
    desc = (
        f"default: test holds out {test_text} and measures generalisation; train has none of these values; "
        f"{val_text}" + (f"; {n_excluded} episode(s) that straddle are excluded" if n_excluded else "")
    )
    purpose = {"train": PURPOSE_TRAIN, "val": PURPOSE_FIT, "test": PURPOSE_TEST}
    return _manifest(groups, split_by, held, assigned, "default_holdout", desc, purpose,
                     val_shares_train=True, seed=VAL_SEED)


def val_sample(pool: Sequence[int], fraction: float = VAL_FRACTION, seed: int = VAL_SEED,
               strata: Mapping[int, str] | None = None) -> list[int]:
    """The val episodes drawn from ``pool``: round(fraction · n), at least one when n ≥ 2 and
    never all of it, in an order fixed by a seeded digest of the episode index. With ``strata``
    (episode -> value, e.g. its operator) the draws go round the strata in turn, so every
    operator is in val once val has as many episodes as there are operators."""
    n = len(pool)
    k = min(max(round(fraction * n), 1 if n >= 2 else 0), max(n - 1, 0))
    order = lambda eps: sorted(eps, key=lambda ep: digest(["ilgate.val", seed, int(ep)]))  # noqa: E731
    if not strata:
        return sorted(order(pool)[:k])
    queues = [order([ep for ep in pool if strata[ep] == v]) for v in sorted(set(strata.values()))]
    picked: list[int] = []
    while len(picked) < k:
        for q in queues:
            if q and len(picked) < k:
                picked.append(q.pop(0))
    return sorted(picked)


# ---- a child release: the parent's split, added episodes in train ----------------------------
def _inherited(groups: Groups, parent: SplitManifest, parent_id: str) -> SplitManifest:
    where = split_of(parent)
    known = set(where) | {x.episode_index for x in parent.excluded}
    missing = sorted(known - set(groups))
    if missing:
        raise SplitError(
            f"the child release lacks the parent's episode(s) {', '.join(map(str, missing[:8]))}; "
            "a child holds every parent episode under its index"
        )
    split_by = list(parent.split_by)
    _require_keys(groups, split_by)
    assigned: dict[int, str | tuple[None, str]] = {}
    excluded_reason = {x.episode_index: x.reason for x in parent.excluded}
    added = []
    for ep in sorted(groups):
        if ep in where:
            assigned[ep] = where[ep]
        elif ep in excluded_reason:
            assigned[ep] = (None, excluded_reason[ep])
        else:
            for key in split_by:
                value = groups[ep][key]
                held_in = parent.group_map.get(key, {}).get(value, "train")
                if held_in not in ("train", EXCLUDED) or value in parent.held_out.get("test", {}).get(
                    key, []
                ):
                    raise SplitError(
                        f"split leak: added episode {ep} carries {key}={value}, which the parent "
                        f"{parent_id} keeps for {held_in}; added episodes may only carry train values"
                    )
            assigned[ep] = "train"
            added.append(ep)
    desc = (
        f"inherited from {parent_id} ({parent.rule}: {parent.description}); {len(added)} added episode(s) "
        "in train, none carries a value held out for val or test"
    )
    purpose = dict(parent.purpose) or {"train": PURPOSE_TRAIN, "val": PURPOSE_FIT, "test": PURPOSE_TEST}
    return _manifest(groups, split_by, parent.held_out, assigned, "inherited", desc, purpose,
                     val_shares_train=parent.rule in ("default_holdout", "inherited"), seed=parent.seed)


# ---- splits file -----------------------------------------------------------------------------
def _from_file(groups: Groups, path: Path, split_by: list[str]) -> SplitManifest:
    rows = _read_splits(path)
    unknown = sorted(set(rows) - set(groups))
    if unknown:
        raise SplitError(f"{path}: episode {unknown[0]} is not in the dataset")
    assigned: dict[int, str | tuple[None, str]] = {}
    for ep in sorted(groups):
        split = rows.get(ep)
        if split is None:
            assigned[ep] = (None, f"not listed in {path.name}")
        elif split == EXCLUDED:
            assigned[ep] = (None, f"marked excluded in {path.name}")
        else:
            assigned[ep] = split
    _require_keys(groups, split_by)
    for key in split_by:
        where: dict[str, dict[str, list[int]]] = {}
        for ep, a in assigned.items():
            if isinstance(a, str):
                where.setdefault(groups[ep][key], {}).setdefault(a, []).append(ep)
        for value, splits in sorted(where.items()):
            if len(splits) > 1:
                parts = [f"{s} (episodes {', '.join(map(str, eps))})" for s, eps in sorted(splits.items())]
                raise SplitError(f"split leak in {path}: {key}={value} is in " + " and ".join(parts))
    episodes: dict[str, list[int]] = {s: sorted(ep for ep, a in assigned.items() if a == s) for s in SPLITS}
    for split in ("train", "test"):
        if not episodes[split]:
            raise SplitError(f"the {split} split is empty: {path} puts no episode in {split}")
    excluded = [
        Exclusion(episode_index=ep, reason=a[1]) for ep, a in assigned.items() if not isinstance(a, str)
    ]
    return SplitManifest(rule="splits_file", description=f"episode -> split from {path.name}",
                         split_by=split_by, held_out={"val": {}, "test": {}}, episodes=episodes,
                         group_map=_group_map(groups, split_by, assigned), excluded=excluded,
                         purpose={"train": PURPOSE_TRAIN, "val": PURPOSE_HELD_VAL, "test": PURPOSE_TEST})


def _read_splits(path: Path) -> dict[int, str]:
    """{"<ep>": "train", ...}, {"train": [eps], ...}, or CSV episode_index,split."""
    if path.suffix.lower() == ".json" and path.is_file():
        try:
            data = loads_json(path.read_bytes())
        except json.JSONDecodeError as exc:
            raise SplitError(f"{path}: not valid JSON: {exc}") from exc
        if isinstance(data, dict) and data and set(data) <= {*SPLITS, EXCLUDED}:
            out: dict[int, str] = {}
            for split, eps in data.items():
                for ep in eps:
                    if int(ep) in out:
                        raise SplitError(f"{path}: episode {ep} is in {out[int(ep)]} and {split}")
                    out[int(ep)] = split
            return out
    rows = read_episode_table(path, "splits")
    out = {}
    for ep, row in rows.items():
        split = str(row.get("split", row.get("value", ""))).strip()
        if split not in (*SPLITS, EXCLUDED):
            raise SplitError(
                f"{path}: episode {ep}: split must be train, val, test or excluded, got {split!r}"
            )
        out[ep] = split
    return out


# ---- no group keys: 80/10/10 -----------------------------------------------------------------
def _random(groups: Groups) -> SplitManifest:
    eps = sorted(groups, key=lambda ep: digest(["ilgate.split", RANDOM_SEED, ep]))
    n = len(eps)
    if n < 2:
        raise SplitError(f"the data is too small to split: {n} episode; train and test each need one")
    n_test = max(1, round(0.1 * n))
    n_val = round(0.1 * n) if n - n_test - round(0.1 * n) >= 1 else 0
    episodes = {"test": sorted(eps[:n_test]), "val": sorted(eps[n_test:n_test + n_val]),
                "train": sorted(eps[n_test + n_val:])}
    return SplitManifest(
        rule="random_80_10_10",
        description=(
            f"no operator/calibration_epoch groups: {len(episodes['train'])}/"
            f"{n_val}/{n_test} episodes train/val/test, ordered by a digest "
            f"seeded with {RANDOM_SEED}"
        ),
        split_by=[],
        held_out={"val": {}, "test": {}},
        episodes=episodes,
        group_map={},
        excluded=[],
        seed=RANDOM_SEED,
        purpose={
            "train": PURPOSE_TRAIN,
            "val": PURPOSE_FIT,
            "test": "measures generalisation to unseen episodes (no groups to hold out)",
        },
    )


def split_of(manifest: SplitManifest) -> dict[int, str]:
    return {ep: split for split, eps in manifest.episodes.items() for ep in eps}

