"""The supervisor of a controller's planning workers: replacement of a lost one, the merge
of their candidates, and nothing left behind."""

from __future__ import annotations

import gc
import os
import signal

import pytest
from contracts import shm_names

import plants
from anytime_mcts.runtime import Controller, RuntimeConfig, WorkerLost


@pytest.mark.slow
def test_the_supervisor_replaces_a_dead_planner_and_the_group_decides_again():
    before = shm_names()
    plant = plants.make("Pendulum-v1")
    config = RuntimeConfig(clock="sim", sims_per_step=20, planners=2, max_restarts=1)
    with Controller(plant, config=config) as ctl:
        sup = ctl.supervisor
        assert len(sup.links) == 2 and sup.spare is None  # several planners keep no spare
        state = plant.reset(1)
        ctl.reset(state, seed=1)
        assert sup.replace_lost() == []  # nobody is lost
        victim = sup.links[1].workers.active
        assert victim is not None
        os.kill(victim.process.pid, signal.SIGKILL)
        victim.process.join(10)
        with pytest.warns(RuntimeWarning, match=rf"worker {victim.id} failed .*; replaced"):
            plant.step(ctl.act(plant.state()))  # the supervisor replaces it, all take over
        new = sup.links[1].workers.active
        assert new is not None and new.id != victim.id and new.process.is_alive()
        assert sup.restarts == 1
        for _ in range(5):  # the group, the new worker among them, plans on
            plant.step(ctl.act(plant.state()))
        assert ctl.summary()["decisions"] >= 1
        # A second loss of that planner in the episode is one more than max_restarts allows.
        again = sup.links[1].workers.active
        os.kill(again.process.pid, signal.SIGKILL)
        again.process.join(10)
        with pytest.raises(WorkerLost, match=r"failed 2 times in one episode \(max_restarts 1\)"):
            ctl.act(plant.state())
    del ctl, sup, victim, new, again  # the semaphores go with the objects that hold them
    gc.collect()
    assert shm_names() <= before
