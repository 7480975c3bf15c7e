"""LTODO services: thin Zenoh adapters around the pure :mod:`ltodo` library.

Each service lives in its own subpackage (``services.executor_client`` is not a service; the motion
executor is the Rust crate ``executor-rs``) and is started with ``python -m services.<name>`` or by
``ltodo up``. Shared plumbing (configuration, bus, health, logging, shutdown) is in
:mod:`services.runtime`.
"""
