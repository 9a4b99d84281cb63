"""Write docs/scenario.md (the scenario file reference) from the section dataclasses.

    python tools/make_scenario_doc.py           # rewrite the file
    python tools/make_scenario_doc.py --check   # exit 1 when the committed file is out of date
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from citysim_twin.scenario.reference import scenario_reference
from citysim_twin.synth.config import SynthConfig

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenario.md"


def render() -> str:
    return scenario_reference({"synthesize": SynthConfig})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the file is current")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = DOC.read_text(encoding="utf-8") if DOC.is_file() else ""
        if current != text:
            print(f"{DOC} is out of date: run python tools/make_scenario_doc.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text, encoding="utf-8")
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
