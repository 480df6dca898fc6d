"""The Ray path (a local instance, num_cpus=2) gives the same records as the process pool."""
import pytest

from gpcbf_gym.bench.parallel import run_many
from gpcbf_gym.bench.runner import DETERMINISTIC_KEYS, compare_records
from gpcbf_gym.bench.spec import EpisodeSpec

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow  # starts a local Ray cluster

TINY = {"map_resolution": 0.2, "n_theta": 16}


def test_ray_local_matches_process_pool(tmp_path, monkeypatch):
    monkeypatch.setenv("GPCBF_GYM_CACHE", str(tmp_path / "cache"))
    specs = [EpisodeSpec(method="gpcbf", env="SimpleNav", seed=s, max_time=4.0, method_config=TINY, fraction_dt=1.0)
             for s in (0, 1)]
    pool = run_many(specs, workers=2, progress=False)
    remote = run_many(specs, workers=2, ray_address="local", progress=False)
    assert not ray.is_initialized()  # a private instance is shut down again
    for p, r in zip(pool, remote):
        assert "error" not in p and "error" not in r, (p.get("error"), r.get("error"))
        assert compare_records(p, r) == []
        assert p["wall_time_s"] > 0 and r["wall_time_s"] > 0
    # the seeds differ in LiDAR noise, so the records must too (the comparison can fail)
    assert compare_records(pool[0], pool[1], [k for k in DETERMINISTIC_KEYS if k != "seed"]) != []
