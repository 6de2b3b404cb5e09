"""The image data set generator: layout, labels against the paper's ranges, physical consistency."""

import csv

import numpy as np
import pytest

from experiments import make_dataset
from vision.classes import CLASS_NAMES


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    make_dataset.main(["--out", str(out), "--n", "60", "--shifted", "12", "--seed", "3"])
    with open(out / "labels.csv") as fh:
        rows = list(csv.DictReader(fh))
    return out, rows


def test_layout_and_split(dataset):
    out, rows = dataset
    main = [r for r in rows if r["split"] != "shifted"]
    assert len(main) == 60 and len(rows) == 72
    counts = {s: sum(r["split"] == s for r in main) for s in ("train", "val", "test")}
    assert counts == {"train": 42, "val": 12, "test": 6}
    for r in rows:
        assert (out / r["path"]).is_file()
        assert r["path"].split("/")[:2] == [r["split"], r["class"]]


def test_labels_follow_the_paper_ranges(dataset):
    _, rows = dataset
    edges = [12.0, 21.7, 30.1]
    for r in rows:
        x = float(r["knife_position_mm"])
        assert CLASS_NAMES.index(r["class"]) == int(np.searchsorted(edges, x, side="right"))


def test_deformation_and_area_are_physical(dataset):
    _, rows = dataset
    x = np.array([float(r["knife_position_mm"]) for r in rows])
    d = np.array([float(r["deformation_pct"]) for r in rows])
    a = np.array([float(r["contour_area_px"]) for r in rows])
    f = np.array([float(r["force_N"]) for r in rows])
    # no deformation before contact at 12.5 mm, monotone in the knife position after it
    assert np.all(d[x < 12.4] == 0.0)
    order = np.argsort(x)
    assert np.all(np.diff(d[order]) >= -0.5)
    assert d.max() > 90.0
    # the phantom's visible area shrinks as it deforms; force grows with indentation
    assert np.corrcoef(d, a)[0, 1] < -0.9
    assert np.corrcoef(np.clip(x - 12.5, 0, None), f)[0, 1] > 0.95


def test_rendering_a_data_set_leaves_the_rigs_shared_model_nominal():
    """The draws go into a private model: a SimBackend built afterwards in the same process (it shares the
    process's cached model) renders exactly what one built before did."""
    from tqdm import tqdm

    from haptic_env.params import RigParams
    from haptic_env.sim.backend import SimBackend
    from haptic_env.sim.randomisation import ViewRandomisation

    def frame():
        b = SimBackend(RigParams())
        b.reset(seed=0)
        img = b.render().copy()
        b.close()
        return img

    before = frame()
    with tqdm(disable=True) as bar:
        make_dataset.render_phantom_images("ecoflex10", np.array([0.01, 0.02]), ViewRandomisation(),
                                           np.random.default_rng(0), 128, bar)
    np.testing.assert_array_equal(frame(), before)


def test_each_image_is_rendered_with_its_own_camera_draw():
    """The camera pose of a draw is in the image it belongs to (not one image late): with only the camera
    jittered, the first image differs from the nominal view and equals a render with the drawn pose."""

    import mujoco
    from tqdm import tqdm

    from haptic_env.params import RigParams, phantom_preset
    from haptic_env.sim.model import RigModel
    from haptic_env.sim.posing import pose_axes
    from haptic_env.sim.randomisation import ViewApplier, ViewRandomisation, draw_view

    still = ViewRandomisation(light_diffuse=(0.4, 0.4), headlight_diffuse=(0.3, 0.3), ambient=(0.25, 0.25),
                              light_offset_m=0.0, colour_jitter=0.0, finishes=("phantom",), camera_shift_m=0.004,
                              camera_tilt_rad=0.0, noise_std=(0.0, 0.0), blur_sigma_px=(0.0, 0.0))
    x = 0.02
    with tqdm(disable=True) as bar:
        got = make_dataset.render_phantom_images("ecoflex10", np.array([x]), still, np.random.default_rng(4), 128,
                                                 bar)[0]["image"]
    rig = RigParams().with_phantom(phantom_preset("ecoflex10"))
    rm = RigModel.build(rig)
    data = mujoco.MjData(rm.model)
    pose_axes(rm, data, x, 0.0)
    applier = ViewApplier(rm.model, rig.phantom.n_columns)
    renderer = mujoco.Renderer(rm.model, height=128, width=128)
    try:
        applier.apply(draw_view(np.random.default_rng(4), still, rig.phantom.colour_rgba))
        renderer.update_scene(data, camera="top")
        lagging = renderer.render().copy()  # the pose of the last forward pass: the nominal one
        mujoco.mj_forward(rm.model, data)
        renderer.update_scene(data, camera="top")
        drawn = renderer.render().copy()
    finally:
        renderer.close()
    assert np.count_nonzero(np.any(drawn != lagging, axis=2)) > 500  # a 4 mm shift moves the scene
    np.testing.assert_array_equal(got, drawn)
