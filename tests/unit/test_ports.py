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
