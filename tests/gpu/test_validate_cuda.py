"""The lift test on CUDA, both collision pipelines (MuJoCo-Warp's once per control step, the default, and every substep),
the noslip solver, Newton's State synchronized every substep (``state_sync="substep"``), MuJoCo-Warp's determinism and
MuJoCo-Warp's blocked Hessian (``hessian="mujoco_warp"``; "auto" is one tile on CUDA too), the Newton solver's own
convergence test after every Hessian rebuild (``early_convergence=False``; on by default), MuJoCo-Warp's contexts
allocated at every call (``kept_scratch=False``; on by default, kept), inside the captured CUDA graph (skipped without CUDA).

    python -m pytest tests/gpu -q
"""

from dataclasses import replace

import numpy as np
import pytest
import warp as wp

pytestmark = pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a CUDA device")


@pytest.mark.parametrize("over", [dict(), dict(collide_every=1), dict(contacts="newton", collide_every=16, contact_gap=0.002),
                                  dict(noslip_iterations=10), dict(state_sync="substep"), dict(deterministic=True),
                                  dict(hessian="mujoco_warp"), dict(early_convergence=False), dict(deterministic=True, early_convergence=False),
                                  dict(deterministic=True, kept_scratch=False)])
def test_palm_squeeze_holds_and_far_hands_fail_under_the_graph(over):
    import trimesh

    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from bimanwarp.validate import LiftTest, validate
    from tests.conftest import BOX, palms_on_box

    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    grasps = np.concatenate([palms_on_box(hands, -0.001), palms_on_box(hands, 0.05)])
    # every trial at the protocol's substeps, pinned (2 grasps get no "auto" screen anyway; test_default_screen_on_cuda)
    cfg = replace(CFG, lift=replace(CFG.lift, **{"screen_substeps": 0, **over}))
    lt = LiftTest(box, hands, 2, cfg, device="cuda")
    r = validate(box, grasps, hands, cfg, lift_test=lt)
    assert lt._graphs.get(cfg.lift.substeps) is not None and lt._use_graph  # captured (collision passes included), no eager fallback
    assert lt.native_substeps == (cfg.lift.state_sync == "control" and cfg.lift.contacts == "mujoco")
    assert r.held[0] and r.success[0], r.displacement[0]
    assert not r.held[1] and np.all(r.displacement[1, [0, 1, 4, 5]] > 10.0)
    again = lt.run(grasps)  # the graph replayed from a reset: the same run, to the GPU's reduction order
    # MuJoCo-Warp 4.1 on an H200 (2026-12-21): replays of a held grasp differed by up to 1.7e-4 m in a 1e-3 m
    # displacement (3.17: below 1e-4); a state the reset missed would move the object by far more
    np.testing.assert_allclose(again["displacement"], r.displacement, atol=5e-4)
    assert np.array_equal(again["displacement"] < cfg.lift.threshold, r.displacement < cfg.lift.threshold)
    if cfg.lift.deterministic:  # MuJoCo-Warp's run-to-run determinism: the replay repeats bit for bit
        np.testing.assert_array_equal(again["displacement"], r.displacement)
    assert (lt._early is not None) == cfg.lift.early_convergence
    if lt._early is not None:  # counted inside the captured graph: most iterations' rebuilds skipped
        assert int(lt._early.skipped.numpy()[0]) > 0
    if cfg.lift.deterministic and not cfg.lift.early_convergence:  # the test before the rebuild: the same bits as without
        on = LiftTest(box, hands, 2, replace(cfg, lift=replace(cfg.lift, early_convergence=True)), device="cuda")
        np.testing.assert_array_equal(on.run(grasps)["final_q"], again["final_q"])
    assert (lt._kept is not None) == cfg.lift.kept_scratch
    if cfg.lift.deterministic and not cfg.lift.kept_scratch:  # the contexts kept: the same bits as allocated at every call
        kept = LiftTest(box, hands, 2, replace(cfg, lift=replace(cfg.lift, kept_scratch=True)), device="cuda")
        np.testing.assert_array_equal(kept.run(grasps)["final_q"], again["final_q"])
        assert kept._kept.contexts == 2


def test_default_screen_on_cuda():
    """The paper protocol's default screen ("auto") on CUDA, for 1,000 grasps: every trial first at 5 substeps under its
    own captured graph, the far hands' falling trials re-run at 16 in the companion (its graph too); the squeezes hold,
    the far hands fail, as without the screen. A lift test of fewer grasps has no screen."""
    import trimesh

    from bimanwarp.config import DEFAULT_VALIDATION as CFG, SCREEN_AUTO_CUDA, SCREEN_AUTO_MIN_GRASPS
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from bimanwarp.validate import LiftTest, validate
    from tests.conftest import BOX, palms_on_box

    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    assert LiftTest(box, hands, SCREEN_AUTO_MIN_GRASPS - 1, CFG, device="cuda").lift.screen_substeps == 0
    h = SCREEN_AUTO_MIN_GRASPS // 2
    grasps = np.concatenate([np.repeat(palms_on_box(hands, -0.001), h, axis=0), np.repeat(palms_on_box(hands, 0.05), h, axis=0)])
    lt = LiftTest(box, hands, len(grasps), CFG, device="cuda")
    assert lt.lift.screen_substeps == SCREEN_AUTO_CUDA and lt.cfg == CFG.on_device(True, len(grasps))
    r = validate(box, grasps, hands, CFG, lift_test=lt)
    assert lt._graphs.get(SCREEN_AUTO_CUDA) is not None and lt._use_graph
    assert lt._companion is not None and lt._companion._graphs.get(CFG.lift.substeps) is not None
    assert r.meta["screen_substeps"] == SCREEN_AUTO_CUDA and r.meta["screen_reruns"] >= 4 * h  # the far hands' falls at least
    assert np.all(r.held[:h]) and np.all(r.success[:h]), r.displacement[:h].max()
    assert not np.any(r.held[h:]) and np.all(r.displacement[h:, [0, 1, 4, 5]] > 10.0)


def test_kept_scratch_leaves_the_graph_a_fraction_of_the_memory():
    """LiftProtocol.kept_scratch on CUDA: the captured control step no longer allocates MuJoCo-Warp's collision and
    solver contexts, so the graph's own memory (CUDA's graph memory pool) is a fraction of what it is with them
    allocated at every call (on the CPU: 0.05 against 1.05 MB per world and control step)."""
    import trimesh

    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.device import graph_memory, release_graph_memory
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from bimanwarp.validate import LiftTest
    from tests.conftest import BOX, palms_on_box

    if graph_memory("cuda") is None:
        pytest.skip("this Warp has no binding for CUDA's graph memory")
    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    # 96 grasps (576 worlds): CUDA's graph memory pool grows in 32 MiB blocks (H100, 2026-12-24: 16 grasps gave 96 MiB
    # allocating against one 32 MiB block kept, a third), so the allocating path must dwarf a block
    grasps = np.repeat(palms_on_box(hands, -0.001), 96, axis=0)
    used = {}
    release_graph_memory("cuda")
    base = graph_memory("cuda")
    for kept in (False, True):
        lt = LiftTest(box, hands, len(grasps), replace(CFG, lift=replace(CFG.lift, kept_scratch=kept, screen_substeps=0)), device="cuda")
        lt.run(grasps, steps=3)
        assert lt._graphs.get(CFG.lift.substeps) is not None
        used[kept] = graph_memory("cuda") - base
        del lt
        release_graph_memory("cuda")
        assert graph_memory("cuda") <= base + 2**20, (kept, graph_memory("cuda"), base)  # that graph's memory given back
    assert used[False] > 0.5e6 * 6 * len(grasps), used  # the collision context alone is ~0.5 MB a world on this box
    assert used[True] < 0.25 * used[False], used


@pytest.mark.parametrize("screen", [8, 6])
def test_screen_captures_both_substep_counts_and_keeps_the_verdicts(screen):
    """LiftProtocol.screen_substeps on CUDA: the first pass at the screen's substeps and the companion's re-runs at the
    protocol's each under a captured graph of its own; the squeeze still holds, the far hands still fail, and the
    far hands' failing trials were the ones re-run."""
    import trimesh

    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from bimanwarp.validate import LiftTest, validate
    from tests.conftest import BOX, palms_on_box

    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    grasps = np.concatenate([palms_on_box(hands, -0.001), palms_on_box(hands, 0.05)])
    cfg = replace(CFG, lift=replace(CFG.lift, screen_substeps=screen))
    lt = LiftTest(box, hands, 2, cfg, device="cuda")
    r = validate(box, grasps, hands, cfg, lift_test=lt)
    assert r.held[0] and r.success[0], r.displacement[0]
    assert not r.held[1] and np.all(r.displacement[1, [0, 1, 4, 5]] > 10.0)
    assert r.meta["screen_reruns"] >= 4  # at least the far hands' four dropped trials ran again at 16
    assert lt._graphs.get(screen) is not None and lt._use_graph
    comp = lt.companion()  # the one those re-runs used (kept)
    assert comp._graphs.get(cfg.lift.substeps) is not None and comp._use_graph


def test_overlap_companion_runs_side_by_side_and_keeps_the_verdicts(monkeypatch):
    """LiftProtocol.overlap_companion on CUDA, three chunks: the second chunk's companion pass runs beside the third
    chunk's first run, each on a CUDA stream of its own (run_together; the first pass captures the companion's graph,
    so it runs one after the other), with the verdicts of the runs one after another."""
    import trimesh

    import bimanwarp.validate as V
    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from tests.conftest import BOX, palms_on_box

    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    grasps = np.concatenate([palms_on_box(hands, 0.05), palms_on_box(hands, -0.001)] * 3)  # far, squeeze: three chunks
    base = replace(CFG.lift, screen_substeps=6, screen_capacity=0.5, duration=30 / CFG.lift.control_hz, max_worlds=12)
    seen, spy, run_together = _side_by_side_spy(V)

    monkeypatch.setattr(V, "run_together", spy)
    r = {o: V.validate(box, grasps, hands, replace(CFG, lift=replace(base, overlap_companion=o)), device="cuda") for o in (False, True)}
    # chunk 1's deferred pass runs beside chunk 2's first run one after the other where the companion has no captured
    # graph yet (its first pass); chunk 2's pass then runs side by side with chunk 3's
    assert len(seen) == 2 and seen[-1] == [True, True], seen
    assert r[True].meta["screen_side_by_side"] == sum(all(x) for x in seen) >= 1
    np.testing.assert_array_equal(r[True].success, r[False].success)
    assert list(r[True].success) == [False, True] * 3 and r[True].meta["screen_reruns"] == r[False].meta["screen_reruns"] >= 18
    assert 0 < r[True].meta["screen_rerun_seconds"] < r[True].meta["sim_seconds"]
    np.testing.assert_allclose(r[True].displacement[1::2], r[False].displacement[1::2], atol=5e-4)  # the squeezes, to the GPU's order


def test_screen_early_start_runs_side_by_side_and_keeps_the_verdicts(monkeypatch):
    """LiftProtocol.screen_early_step on CUDA: with the companion's graph captured (a warm-up run, as the bench's), the
    far hands' trials start their full-substep re-run beside the rest of the screen's pass, each on a CUDA stream of its
    own, with the verdicts of the screen without it."""
    import trimesh

    import bimanwarp.validate as V
    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from tests.conftest import BOX, palms_on_box

    hands = HandPair(device="cuda")
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    grasps = np.concatenate([palms_on_box(hands, 0.05), palms_on_box(hands, -0.001)])  # far, squeeze
    base = replace(CFG.lift, screen_substeps=6, screen_capacity=0.5, duration=30 / CFG.lift.control_hz)
    seen, spy, run_together = _side_by_side_spy(V)

    r = {}
    for step in (0, 10):
        cfg = replace(CFG, lift=replace(base, screen_early_step=step))
        lt = V.LiftTest(box, hands, 2, cfg, device="cuda")
        lt.run(grasps, steps=2, substeps=6)  # the graphs captured first: the pass's and the companion's
        lt.companion().run(grasps[:1], steps=2)
        monkeypatch.setattr(V, "run_together", spy)
        r[step] = V.validate(box, grasps, hands, cfg, lift_test=lt)
        monkeypatch.setattr(V, "run_together", run_together)
    assert seen == [[True, True]], seen
    assert r[10].meta["screen_side_by_side"] == 1 and r[10].meta["screen_early_reruns"] == 6 == r[10].meta["screen_early_flagged"]
    np.testing.assert_array_equal(r[10].success, r[0].success)
    assert list(r[10].success) == [False, True] and r[10].meta["screen_reruns"] == r[0].meta["screen_reruns"]
    assert 0 <= r[10].meta["screen_rerun_seconds"] < r[10].meta["sim_seconds"]
    np.testing.assert_allclose(r[10].displacement[1], r[0].displacement[1], atol=5e-4)  # the squeeze, to the GPU's order


def _side_by_side_spy(V):
    """([per run_together call: its runs' side_by_side], a stand-in for V.run_together that records them, the original)."""
    seen, run_together = [], V.run_together

    def spy(runs):
        out = run_together(runs)
        seen.append([bool(o.get("side_by_side")) for o in out])
        return out

    return seen, spy, run_together


def test_mujoco_c_engine_refuses_cuda_before_building():
    """LiftProtocol.engine "mujoco_c" is MuJoCo C on the CPU: on CUDA one clear error, before any model is built."""
    import trimesh

    from bimanwarp.config import DEFAULT_VALIDATION as CFG
    from bimanwarp.errors import BimanwarpError
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import make_object
    from bimanwarp.validate import LiftTest
    from tests.conftest import BOX

    m = trimesh.creation.box(BOX)
    with pytest.raises(BimanwarpError, match="runs on the CPU"):
        LiftTest(make_object(m.vertices, m.faces, name="box"), HandPair(device="cuda"), 1,
                 replace(CFG, lift=replace(CFG.lift, engine="mujoco_c")), device="cuda")
