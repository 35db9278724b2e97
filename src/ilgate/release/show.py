"""A readable summary of a release: splits, groups, success rates, statistics (rich tables)."""

from __future__ import annotations

from collections import Counter, defaultdict

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from ilgate.errors import NotFoundError
from ilgate.release.freeze import load_release
from ilgate.release.manifest import EXCLUDED, SPLITS, Episode, ReleaseManifest
from ilgate.workspace import Workspace

COLUMNS = (*SPLITS, EXCLUDED)


def _success(eps) -> str:
    known = [e.success for e in eps if e.success is not None]
    if not known:
        return "-"
    return f"{sum(known)}/{len(known)} ({100 * sum(known) / len(known):.0f}%)"


def _vec(values: list[float], limit: int = 4) -> str:
    text = " ".join(f"{v:.3g}" for v in values[:limit])
    return text + (f" … ({len(values)})" if len(values) > limit else "")


def _row(table: Table, *cells: object) -> None:
    """Cells as plain Text: group values, feature names and reasons are dataset strings, and a
    value such as ``[/red]`` would otherwise be parsed as rich markup (and fail)."""
    table.add_row(*(Text(str(c)) for c in cells))


def _source(e) -> str:
    """Where an episode came from: a demonstration (with its DART σ) or a DAgger round."""
    if e.dagger_round is not None:
        return f"dagger round {e.dagger_round}"
    return "demo" + (f" (DART σ {e.noise_sigma:g})" if e.noise_sigma else "")


def lineage(ws: Workspace, m: ReleaseManifest, limit: int = 100) -> list[str]:
    """The release's ancestors, parent first; an ancestor the store lacks ends the chain with a note."""
    chain: list[str] = []
    parent = m.parent
    while parent and len(chain) < limit:
        chain.append(parent)
        try:
            parent = load_release(ws, parent)[0].parent
        except NotFoundError:
            chain[-1] += " (not in this store)"
            break
    return chain


def summary(m: ReleaseManifest, lineage: list[str] | None = None) -> dict:
    """Counts behind the tables (also the --json form of `show`, beside the manifest's ids).

    ``lineage``: the release's ancestors, parent first (``ilgate show`` walks the store)."""
    by_split: defaultdict[str, list[Episode]] = defaultdict(list)
    for e in m.episodes:
        by_split[e.split].append(e)
    return {
        "release_id": m.release_id,
        "parent": m.parent,
        "lineage": list(lineage or ([m.parent] if m.parent else [])),
        "rule": m.splits.rule,
        "description": m.splits.description,
        "purpose": dict(m.splits.purpose),
        "sources": {
            src: dict(Counter(e.split for e in m.episodes if _source(e) == src))
            for src in sorted({_source(e) for e in m.episodes})
        },
        "splits": {
            s: {
                "episodes": len(by_split[s]),
                "frames": sum(e.length for e in by_split[s]),
                "success": sum(1 for e in by_split[s] if e.success),
                "success_known": sum(1 for e in by_split[s] if e.success is not None),
            }
            for s in COLUMNS
        },
        "groups": {
            key: {
                value: dict(Counter(e.split for e in m.episodes if e.groups.get(key) == value))
                for value in sorted({e.groups[key] for e in m.episodes if key in e.groups})
            }
            for key in sorted({k for e in m.episodes for k in e.groups})
        },
        "cameras": [c.model_dump(mode="json") for c in m.task_card.cameras],
        "files": len(m.files),
        "bytes": sum(f.size for f in m.files),
        "stats_digest": m.stats.digest,
    }


def render(m: ReleaseManifest, lineage: list[str] | None = None) -> Group:
    card = m.task_card
    size = sum(f.size for f in m.files)
    chain = " <- ".join(lineage) if lineage else (m.parent or "-")
    head = Text.assemble(
        (m.release_id, "bold"),
        f"  parent {chain}  {m.source}  {len(m.files)} files, {size / 1e6:.2f} MB\n",
        f"task {card.task} ({card.env_name or 'no simulator'})  robot {card.robot}  controller "
        f"{card.controller}  "
        f"fps {card.fps}\n",
        f"action {card.action_key} ({card.action_semantics})  state {card.state_key}  "
        f"env state {card.env_state_key or '-'}\n",
        *(f"camera {c.name} {c.height}x{c.width} ({c.encoding.get('codec', '?')}, "
          f"{c.encoding.get('pix_fmt', '?')}) -> {c.key}{': ' + c.sees if c.sees else ''}\n"
          for c in card.cameras),
        f"split rule {m.splits.rule}: {m.splits.description}",
        *(f"\n  {split}: {text}" for split, text in sorted(m.splits.purpose.items())),
    )

    splits = Table(title="Episodes per split")
    for col in ("split", "episodes", "frames", "success"):
        splits.add_column(col, justify="left" if col == "split" else "right")
    for s in COLUMNS:
        eps = [e for e in m.episodes if e.split == s]
        _row(splits, s, len(eps), sum(e.length for e in eps), _success(eps))

    groups = Table(title="Episodes per group and split (* = kept independent across splits)")
    for col in ("key", "value", *COLUMNS, "success"):
        groups.add_column(col, justify="left" if col in ("key", "value") else "right")
    for key in sorted({k for e in m.episodes for k in e.groups}):
        mark = "*" if key in m.splits.split_by else ""
        for value in sorted({e.groups[key] for e in m.episodes if key in e.groups}):
            eps = [e for e in m.episodes if e.groups.get(key) == value]
            counts: Counter[str] = Counter(e.split for e in eps)
            _row(groups, key + mark, value, *(counts.get(s, 0) or "" for s in COLUMNS), _success(eps))

    stats = Table(
        title=f"Train-only statistics (std floor {m.stats.std_floor:g}, digest {m.stats.digest[:12]}…)"
    )
    for col in ("feature", "dim", "frames", "mean", "std", "min", "max"):
        stats.add_column(col, justify="left" if col in ("feature", "mean", "std") else "right")
    for name, st in m.stats.features.items():
        _row(stats, name, len(st.mean), st.count, _vec(st.mean), _vec(st.std), f"{min(st.min):.3g}",
             f"{max(st.max):.3g}")

    sources = Table(title="Episodes per source (demonstrations never mix with DAgger labels)")
    for col in ("source", *COLUMNS, "success"):
        sources.add_column(col, justify="left" if col == "source" else "right")
    for src in sorted({_source(e) for e in m.episodes}):
        eps = [e for e in m.episodes if _source(e) == src]
        counts = Counter(e.split for e in eps)
        _row(sources, src, *(counts.get(s, 0) or "" for s in COLUMNS), _success(eps))

    parts: list[RenderableType] = [head, splits, sources, groups, stats]
    if m.splits.excluded:
        excl = Table(title="Excluded episodes")
        excl.add_column("episode", justify="right")
        excl.add_column("reason")
        for x in m.splits.excluded:
            _row(excl, x.episode_index, x.reason)
        parts.append(excl)
    return Group(*parts)
