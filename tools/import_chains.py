"""Which heavy libraries an `ilgate` command loads, and through which ilgate modules.

    .venv/bin/python tools/import_chains.py [--import MODULE] [-- ARGS...]

Runs ``ilgate ARGS`` in this process (or only imports MODULE) and prints, for each heavy library
that ends up in ``sys.modules``, the chain of ilgate modules on the stack when it was first
imported (outermost first): the import line to move is the last link. Exit 1 if any was loaded.
"""

from __future__ import annotations

import argparse
import importlib
import sys

HEAVY = ("torch", "lerobot", "robosuite", "mujoco", "scipy", "matplotlib", "pandas", "ray", "mlflow", "wandb")


class _Watch:
    """A meta-path finder that finds nothing: it records who asked for a heavy top-level package."""

    def __init__(self) -> None:
        self.chains: dict[str, list[str]] = {}

    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top in HEAVY and top not in self.chains:
            frame, chain = sys._getframe(1), []
            while frame is not None:
                module = frame.f_globals.get("__name__", "")
                if module.startswith("ilgate") and (not chain or chain[-1] != module):
                    chain.append(module)
                frame = frame.f_back
            self.chains[top] = chain[::-1]
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--import", dest="module", help="Only import this module (e.g. ilgate.cli).")
    ap.add_argument("args", nargs="*", help="ilgate's arguments (after --).")
    opts = ap.parse_args()
    watch = _Watch()
    sys.meta_path.insert(0, watch)
    if opts.module:
        importlib.import_module(opts.module)
    else:
        from ilgate.cli import app  # noqa: PLC0415 - after the watch is installed

        try:
            app(opts.args, prog_name="ilgate")
        except SystemExit:
            pass
    loaded = [top for top in HEAVY if top in sys.modules]
    for top in loaded:
        print(f"{top:<11} via {' -> '.join(watch.chains.get(top, [])) or '(not ilgate)'}", file=sys.stderr)
    print(f"{len(sys.modules)} modules; heavy: {', '.join(loaded) or 'none'}", file=sys.stderr)
    return 1 if loaded else 0


if __name__ == "__main__":
    sys.exit(main())
