"""pipelines.map end to end on a tiny fake site (stand-in detector and ortho builder)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from distributed import Client, LocalCluster
from fixtures.fake_site import ORTHO_BOX, disc_detector, fake_ortho_builder, make_fake_site

from catalog.db import read_catalog, validate_catalog
from pipelines.map import build_site_catalog, main
from pipelines.stage_config import load_map_config
from pipelines.stage_detect import WORKER_MALLOC_ENV, local_cluster
from pipelines.stages import StageError


@pytest.fixture(scope="module")
def client():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        with Client(cluster) as c:
            yield c


@pytest.fixture(scope="module")
def built(tmp_path_factory, client):
    root = tmp_path_factory.mktemp("site")
    toml = make_fake_site(root, seed=0)
    summary = build_site_catalog(toml, root / "build", detector=disc_detector, ortho_builder=fake_ortho_builder,
                                 client=client)
    return root, toml, summary


def _build(toml: Path, build_root: Path, **kwargs):
    return build_site_catalog(toml, build_root, detector=disc_detector, ortho_builder=fake_ortho_builder, **kwargs)


def test_catalog_matches_truth(built):
    root, _, summary = built
    assert set(summary["stages"].values()) == {"ran"}
    catalog_dir = Path(summary["catalog_dir"])
    assert validate_catalog(catalog_dir)["n_craters"] == summary["n_craters"] == 40
    craters = read_catalog(catalog_dir).sort_values("x_m").reset_index(drop=True)
    truth = pd.read_parquet(root / "in" / "truth.parquet").sort_values("x_m").reset_index(drop=True)
    np.testing.assert_allclose(craters.x_m, truth.x_m, atol=0.3)
    np.testing.assert_allclose(craters.diameter_m, truth.diameter_m, rtol=0.15)
    assert summary["n_tiles"] == 4 and craters.crater_id.is_unique
    assert summary["precision"] == summary["recall"] == 1.0


def test_high_resolution_wins_where_covered(built):
    craters = read_catalog(built[2]["catalog_dir"])
    inside = craters.x_m.between(ORTHO_BOX[0] + 8, ORTHO_BOX[2] - 8) & craters.y_m.between(ORTHO_BOX[1] + 8,
                                                                                            ORTHO_BOX[3] - 8)
    assert inside.sum() > 0
    assert (craters.source[inside] == "descent_ortho").all()
    assert (craters.source[~craters.x_m.between(*ORTHO_BOX[::2]) | ~craters.y_m.between(*ORTHO_BOX[1::2])]
            == "nac").all()


def test_depth_from_dem(built):
    craters = read_catalog(built[2]["catalog_dir"])
    measurable = craters.diameter_m >= 4.0
    assert np.isfinite(craters.depth_m[measurable]).all()
    np.testing.assert_allclose(craters.depth_m[measurable], 0.2 * craters.diameter_m[measurable], rtol=0.3)
    assert (craters.sigma_depth_m[measurable] > 0).all()


def test_rerun_skips_and_force_reruns_only_what_changed(built, client):
    root, toml, first = built
    again = _build(toml, root / "build", client=client)
    assert set(again["stages"].values()) == {"skipped"}
    forced = _build(toml, root / "build", client=client, force=("merge",))
    assert forced["stages"]["merge"] == "ran"
    assert forced["stages"]["depth"] == "skipped"  # merge output identical -> downstream up to date


def test_dask_result_equals_serial(tmp_path, built):
    first = built[2]
    serial = _build(make_fake_site(tmp_path, seed=0), tmp_path / "build")  # same site, no cluster
    a = json.loads((Path(first["catalog_dir"]) / "manifest.json").read_text())
    b = json.loads((Path(serial["catalog_dir"]) / "manifest.json").read_text())
    assert a["content_sha256"] == b["content_sha256"] and a["n_craters"] == b["n_craters"]


def test_existing_scheduler_from_environment(tmp_path, built, client, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", client.scheduler.address)
    via_env = _build(make_fake_site(tmp_path, seed=0), tmp_path / "build")
    a = json.loads((Path(built[2]["catalog_dir"]) / "manifest.json").read_text())
    b = json.loads((Path(via_env["catalog_dir"]) / "manifest.json").read_text())
    assert a["content_sha256"] == b["content_sha256"]
    assert len(client.scheduler_info()["workers"]) == 2


def test_failing_stage_names_itself_and_keeps_earlier_outputs(tmp_path):
    toml = make_fake_site(tmp_path, seed=1, with_descent=False)

    def broken(*args, **kwargs):
        raise RuntimeError("detector exploded")

    _build(toml, tmp_path / "build")
    catalog_before = (tmp_path / "build" / "fake1" / "catalog" / "manifest.json").read_text()
    with pytest.raises(StageError, match="stage 'orbital_detect' failed: RuntimeError: detector exploded"):
        build_site_catalog(toml, tmp_path / "build", detector=broken, ortho_builder=fake_ortho_builder)
    assert (tmp_path / "build" / "fake1" / "site" / "site.json").is_file()
    assert (tmp_path / "build" / "fake1" / "catalog" / "manifest.json").read_text() == catalog_before
    assert not list((tmp_path / "build" / "fake1").glob(".*tmp"))


def test_bad_config_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[site]\nkind = "real"\n[merge]\nfuse_distance = 1.0\n')
    with pytest.raises(ValueError, match=r"bad.toml \[site\]: a real site needs"):
        load_map_config(bad)
    bad.write_text('[site]\nkind = "synthetic"\n[merge]\nfuse_distance = 1.0\n')
    assert main(["--site", str(bad)]) == 2
    assert "unknown keys ['fuse_distance']" in capsys.readouterr().err
    assert main(["--site", "no_such_site"]) == 2


def test_label_style_setting_reaches_the_detector(tmp_path):
    toml = make_fake_site(tmp_path, seed=1)
    toml.write_text(toml.read_text().replace("[ortho_detect]\n", '[ortho_detect]\nlabel_style = "visible"\n'))
    config = load_map_config(toml)
    assert (config.orbital_detect.label_style, config.ortho_detect.label_style) == ("nac", "visible")
    styles = []

    def recording_detector(*args, config=None, **kwargs):
        styles.append(config.cnn_label_style)
        return disc_detector(*args, **kwargs)

    build_site_catalog(toml, tmp_path / "build", detector=recording_detector, ortho_builder=fake_ortho_builder)
    assert set(styles) == {"nac", "visible"}
    toml.write_text(toml.read_text().replace('label_style = "visible"', 'label_style = "sharp"'))
    with pytest.raises(ValueError, match="label_style must be one of"):
        load_map_config(toml)


def _worker_malloc_environment() -> dict[str, str]:
    import os
    return {k: os.environ.get(k, "") for k in WORKER_MALLOC_ENV}


def test_local_cluster_workers_keep_large_blocks_on_the_heap():
    """Dask's default worker environment pins glibc's mmap threshold at 128 KiB (every detector array a fresh,
    re-zeroed mmap); the local cluster the pipeline starts overrides it in the worker processes."""
    with local_cluster(1) as cluster, Client(cluster) as c:
        (environ,) = c.run(_worker_malloc_environment).values()
    assert environ == {k: str(v) for k, v in WORKER_MALLOC_ENV.items()}
