"""The processes of one run (`jax.distributed`): joining them, which one speaks, and the values
they agree on at a chunk boundary.

Every process runs the same host loop on its part of the global arrays. Process 0 alone writes
the run directory's own files (metrics.jsonl, TensorBoard, config.json) and the console; all of
them take part in each checkpoint, as orbax requires. With one process every function here is
the identity and costs nothing.
"""

from __future__ import annotations

import socket
import sys
import time

from soc_jax import errors
from soc_jax.config import Config, ConfigError


def initialize(cfg: Config) -> None:
    """Join the run's other processes when the config (or JAX_COORDINATOR_ADDRESS with a
    cluster's environment) says the run spans several; must come before JAX's first device use.
    """
    if cfg.num_processes == 1:
        return
    if cfg.coordinator_address and cfg.process_id > 0:
        _wait_for_coordinator(cfg.coordinator_address, COORDINATOR_WAIT_S)
    import jax

    try:
        jax.distributed.initialize(
            coordinator_address=cfg.coordinator_address or None,
            num_processes=cfg.num_processes or None,
            process_id=None if cfg.process_id < 0 else cfg.process_id,
        )
    except ValueError as err:  # what the cluster's environment did not say
        raise ConfigError(
            f"num_processes={cfg.num_processes}: {err} (give coordinator_address=HOST:PORT and "
            "process_id=I, or run under SLURM / Open MPI)"
        ) from None


# Seconds a process other than 0 waits for the coordinator (process 0) to answer. JAX's own
# wait ends in an abort with a C++ stack trace, after 5 minutes; this one ends in one line.
COORDINATOR_WAIT_S = 60


def _wait_for_coordinator(address: str, seconds: float) -> None:
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        raise ConfigError(f"coordinator_address={address!r}: expected HOST:PORT")
    deadline = time.monotonic() + seconds
    while True:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=2):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise ConfigError(
                    f"coordinator_address={address}: nothing answered there for {seconds:.0f} s "
                    f"({errors.reason(err)}); start process 0 first, at that address"
                ) from None
            time.sleep(0.5)


def count() -> int:
    import jax

    return jax.process_count()


def is_primary() -> bool:
    import jax

    return jax.process_index() == 0


def warn(text: str) -> None:
    """A warning on stderr, once per run: from process 0 only."""
    if is_primary():
        print(f"warning: {text}", file=sys.stderr, flush=True)


def from_primary(value: int) -> int:
    """Process 0's `value`, on every process."""
    if count() == 1:
        return value
    import numpy as np
    from jax.experimental import multihost_utils

    return int(multihost_utils.broadcast_one_to_all(np.int32(value)))


def largest(value: int) -> int:
    """The largest `value` of all processes, on every process: e.g. the signal one of them got."""
    if count() == 1:
        return value
    import numpy as np
    from jax.experimental import multihost_utils

    return int(np.max(multihost_utils.process_allgather(np.int32(value))))


def barrier(name: str) -> None:
    """Wait until every process reaches the barrier called `name`."""
    if count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
