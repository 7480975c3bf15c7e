"""``python -m services.perception``."""

from services.perception.service import main

if __name__ == "__main__":
    raise SystemExit(main())
