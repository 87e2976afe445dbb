"""The registry of simulators in one process (wmr_sim.peers), without ROS."""

from wmr_sim.peers import PeerRegistry


def test_found_now_or_when_it_registers_and_forgotten_waits_are_not_called():
    registry, got = PeerRegistry(), []
    a, b = object(), object()
    registry.register('/robot1/sim/ground_truth', a)
    assert registry.find('/robot1/sim/ground_truth', got.append) and got == [a]
    assert not registry.find('/robot2/sim/ground_truth', got.append)
    late = []
    assert not registry.find('/robot3/sim/ground_truth', late.append)
    registry.forget(late.append)
    registry.register('/robot2/sim/ground_truth', b)
    registry.register('/robot3/sim/ground_truth', b)
    assert got == [a, b] and late == []


def test_unregister_only_forgets_its_own_core():
    registry, got = PeerRegistry(), []
    a, b = object(), object()
    registry.register('/r/sim/ground_truth', a)
    registry.unregister('/r/sim/ground_truth', b)          # not its core: kept
    assert registry.find('/r/sim/ground_truth', got.append) and got == [a]
    registry.unregister('/r/sim/ground_truth', a)
    assert not registry.find('/r/sim/ground_truth', got.append)
