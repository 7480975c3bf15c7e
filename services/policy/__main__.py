"""``python -m services.policy``."""

from services.policy.service import main

if __name__ == "__main__":
    raise SystemExit(main())
