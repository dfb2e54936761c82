import contextlib
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from emrm_drake import ArmSpec, SerpentineSpec

# The specs every kinematic/dynamic cross-check runs on (N = 1, 2, 3, 6 and the JPL arm).
SPECS = {
    "emrm1": ArmSpec(modules=1),
    "emrm2": ArmSpec(),
    "emrm3": ArmSpec(modules=3),
    "emrm6": ArmSpec(modules=6),
    "link": ArmSpec(modules=1, end_effector=None),
    "jpl": SerpentineSpec(),
}


@pytest.fixture
def rng():
    return np.random.default_rng(20121214)


def random_q(spec, rng, count):
    chain = spec.chain()
    return rng.uniform(chain.lower_limits, chain.upper_limits, size=(count, chain.num_dof))


def listening_addresses(port: int) -> set[str]:
    """The local addresses with a socket listening on TCP `port` (Linux /proc/net)."""
    import ipaddress
    import socket

    found = set()
    for path, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        try:
            lines = open(path).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, p = local.split(":")
            if state != "0A" or int(p, 16) != port:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(address)
            if family == socket.AF_INET:
                found.add(str(ipaddress.IPv4Address(raw[::-1])))
            else:  # four little-endian 32-bit words
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                found.add(str(ipaddress.IPv6Address(words)))
    return found


@contextlib.contextmanager
def dask_processes(port: int, worker_args: list[str], settle_s: float = 0.0):
    """`dask scheduler` on 127.0.0.1:`port` and one `dask worker` (`worker_args` after its
    address), each its own process, as a cluster user starts them; yields (address, the
    processes), to which a test may add its own to be stopped with them."""
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    address = f"tcp://127.0.0.1:{port}"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **quiet)]
    try:
        time.sleep(settle_s)
        procs.append(subprocess.Popen([dask, "worker", address, *worker_args, "--host",
                                       "127.0.0.1", "--no-dashboard"], **quiet))
        time.sleep(settle_s)
        yield address, procs
    finally:
        for p in procs[::-1]:
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
