"""``python -m services.topology``."""

from services.topology.service import main

if __name__ == "__main__":
    raise SystemExit(main())
