"""The port plan's instance claims."""
import subprocess
import sys

from landing_contract.ports import free_instance, release_instance


def test_free_instance_claims_across_processes():
    """Two processes looking for a free instance at once never get the same one: the first
    holds a machine-wide claim until it releases it (or dies)."""
    n = free_instance(40)
    try:
        other = subprocess.run([sys.executable, "-c", "from landing_contract.ports import"
                                " free_instance; print(free_instance(40))"],
                               capture_output=True, text=True, check=True)
        assert int(other.stdout) > n
    finally:
        release_instance(n)
    again = subprocess.run([sys.executable, "-c", "from landing_contract.ports import"
                            " free_instance; print(free_instance(40))"],
                           capture_output=True, text=True, check=True)
    assert int(again.stdout) == n


def test_no_two_instances_share_a_port():
    """Every port of every instance 0..99 is its own: an autopilot streams to its ground station's
    and offboard ports, so an overlap (PX4's 14540 + N offboard meets 14550 + N at N = 10) is
    one stack's telemetry in another's ground station."""
    from landing_contract.ports import MAX_INSTANCES, Ports

    owner: dict[int, tuple[int, str]] = {}
    for n in range(MAX_INSTANCES):
        for link, port in Ports(n).all().items():
            assert port not in owner, f"instance {n} {link} = {port} is also {owner[port]}"
            owner[port] = (n, link)
    assert Ports(0).offboard == 14540 and Ports(0).gcs == 14550 and Ports(0).hil == 4560   # PX4's
