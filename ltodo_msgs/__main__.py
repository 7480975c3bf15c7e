"""``python -m ltodo_msgs``: regenerate the Python bindings from ``proto/``."""

from ltodo_msgs._generate import PROTO_DIR, generate

if __name__ == "__main__":
    generate(force=True)
    print(f"generated ltodo_msgs from {PROTO_DIR}")
