"""``python -m citysim_twin`` — same as the ``citysim-twin`` console script."""

from citysim_twin.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
