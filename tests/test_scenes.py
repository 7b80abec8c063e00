"""Neural MP scenes: asset ranges, placement, MuJoCo export, problem sampling, problem JSON."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from envs_mjx.assets.scenes import (  # noqa: E402
    CATEGORIES,
    CONFIGS,
    CollisionChecker,
    OrientedBox,
    Problem,
    ProblemConfig,
    SceneConfig,
    SupportConfig,
    generate_scene,
    load_problems,
    make_asset,
    make_support,
    penetration,
    sample_problems,
    write_problems,
)

N_PER_CATEGORY = 150  # 7 categories + the support: 1,200 sampled assets


def _range_fields(cfg) -> dict[str, tuple]:
    return {
        f.name[: -len("_range")]: getattr(cfg, f.name)
        for f in dataclasses.fields(cfg)
        if f.name.endswith("_range")
    }


def _check_ranges(asset, cfg):
    ranges = _range_fields(cfg)
    assert set(asset.params) == set(ranges), (asset.category, set(asset.params) ^ set(ranges))
    for k, (lo, hi) in ranges.items():
        assert lo <= asset.params[k] <= hi, (asset.name, k, asset.params[k], lo, hi)


def _own_overlap(asset) -> float:
    """Deepest overlap of the asset's regions (free space) with its own boxes."""
    return max((penetration(r, b)[0] for r in asset.regions for b in asset.boxes), default=0.0)


# ----------------------------------------------------------------------------- geometry


def test_penetration_golden():
    a = OrientedBox.make([0, 0, 0], [0.5, 0.5, 0.5])
    b = OrientedBox.make([0.9, 0.0, 0.0], [0.5, 0.5, 0.5])
    depth, n = penetration(a, b)  # x overlap: 0.5 + 0.5 - 0.9 = 0.1, pushes b along +x
    assert depth == pytest.approx(0.1)
    np.testing.assert_allclose(n, [1, 0, 0], atol=1e-12)
    # A unit cube turned 45 deg about z reaches sqrt(2)/2 = 0.707 along x: at x = 1.25 the
    # gap to a's face at 0.5 is 1.25 - 0.5 - 0.707 = 0.043 > 0, so they are separated.
    c = OrientedBox.make(
        [1.25, 0, 0], [0.5, 0.5, 0.5], [math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)]
    )
    assert penetration(a, c)[0] < 0
    assert penetration(a, c.shifted([-0.1, 0, 0]))[0] == pytest.approx(0.1 - 0.0429, abs=1e-3)


# ----------------------------------------------------------------------------- assets


@pytest.mark.parametrize("category", CATEGORIES)
def test_asset_ranges(category):
    rng = np.random.default_rng(123)
    cfg = CONFIGS[category]()
    for i in range(N_PER_CATEGORY):
        floor = float(rng.uniform(-0.3, 0.3))
        a = make_asset(category, rng, cfg, floor, name=f"{category}{i}")
        _check_ranges(a, cfg)
        assert a.boxes and a.regions
        for b in a.boxes + a.regions:
            assert np.all(b.half_extents > 0) and np.isfinite(b.position).all()
            assert np.linalg.norm(b.quaternion) == pytest.approx(1.0)
        # Regions are free space of their own asset.
        assert _own_overlap(a) < 1e-9, (a.name, _own_overlap(a))
        z = np.concatenate([b.corners()[:, 2] for b in a.boxes])
        base = floor + (a.params["bottom"] if category == "cubby" else 0.0)
        assert z.min() >= base - 0.03  # a dishwasher door opened flat dips by its thickness
        top = a.params.get("top", a.params.get("height"))
        assert z.max() <= floor + top + 1e-9
    # The shelf's box count follows its sampled counts.
    if category == "shelf":
        p = a.params
        n = (
            p["num_boards"]
            + (p["backboard_thickness"] >= 0.005)
            + p["num_vertical_boards"]
            + p["num_side_columns"]
        )
        assert len(a.boxes) == n


def test_support_ranges():
    rng = np.random.default_rng(0)
    cfg = SupportConfig()
    for _ in range(N_PER_CATEGORY):
        s = make_support(rng, cfg)
        _check_ranges(s, cfg)
        (b,) = s.boxes
        assert b.position[2] + b.half_extents[2] == pytest.approx(s.params["height"])


def test_door_angles_are_applied():
    rng = np.random.default_rng(5)
    a = make_asset("microwave", rng)
    door = a.boxes[-1]
    # The door's yaw relative to the microwave's body is -opening_angle (hinged on +y side).
    body_yaw = 2 * math.atan2(a.boxes[0].quaternion[3], a.boxes[0].quaternion[0])
    door_yaw = 2 * math.atan2(door.quaternion[3], door.quaternion[0])
    d = (door_yaw - body_yaw + math.pi) % (2 * math.pi) - math.pi
    assert d == pytest.approx(-a.params["opening_angle"], abs=1e-9)


# ----------------------------------------------------------------------------- scenes

SEEDS = range(8)


@pytest.fixture(scope="module")
def scenes():
    return [generate_scene(s) for s in SEEDS]


def test_scene_counts_and_determinism(scenes):
    cfg = SceneConfig()
    for sc in scenes:
        names = [a.name for a in sc.assets] + list(sc.dropped)
        for cat in CATEGORIES:
            lo, hi = getattr(cfg, f"num_{cat}_range")
            assert lo <= sum(n.rstrip("0123456789") == cat for n in names) <= hi
    again = generate_scene(SEEDS[3])
    ref = scenes[3]
    assert [a.name for a in again.assets] == [a.name for a in ref.assets]
    for x, y in zip(again.boxes(), ref.boxes(), strict=True):
        np.testing.assert_array_equal(x.position, y.position)
    assert [o.name for o in again.objects] == [o.name for o in ref.objects]


def test_placed_assets_collision_free(scenes):
    placed_any = 0
    for sc in scenes:
        for i, a in enumerate(sc.assets):
            for b in a.boxes:
                assert penetration(sc.keepout, b)[0] <= 0, (sc.seed, a.name)
            for other in sc.assets[i + 1 :]:
                for b in a.boxes:
                    for c in other.boxes:
                        assert penetration(b, c)[0] <= 0, (sc.seed, a.name, other.name)
            placed_any += 1
        obbs = [o.obb() for o in sc.objects]
        solids = [b for a in sc.assets for b in a.boxes] + [sc.keepout]
        for j, ob in enumerate(obbs):
            ob = ob.shrunk(1e-3)
            assert all(penetration(ob, s)[0] <= 0 for s in solids), (sc.seed, j)
            assert all(penetration(ob, o2.shrunk(1e-3))[0] <= 0 for o2 in obbs[j + 1 :])
    assert placed_any >= 3 * len(scenes)
    assert sum(len(sc.objects) for sc in scenes) > 0


def test_scene_compiles(scenes):
    sc = scenes[0]
    m = sc.to_mj_model(with_robot=False)
    assert m.ngeom >= len(sc.boxes())
    m = sc.to_mj_model(with_robot=True)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert m.body("link0").id >= 0 and np.isfinite(d.qpos).all()
    assert m.geom(f"{sc.assets[0].name}_box0").id >= 0


# ----------------------------------------------------------------------------- problems


@pytest.fixture(scope="module")
def problems(scenes):
    out = []
    for sc in (scenes[2], scenes[5]):
        out += sample_problems(sc, 6, seed=sc.seed)
    return out


def test_problems_valid(problems, scenes):
    import jax

    from envs_mjx.robots.panda.kinematics import PandaKinematics

    assert len(problems) >= 10
    assert any(p.in_hand is not None for p in problems)
    assert any("_tight" in p.name for p in problems)
    regions = [r for sc in (scenes[2], scenes[5]) for _, r in sc.regions]
    checkers = {}
    fk = None
    for p in problems:
        # One compiled checker per obstacle set, rebuilt from the problem's own JSON fields.
        key = json.dumps(p.obstacles)
        if key not in checkers:
            checkers[key] = CollisionChecker(p.obstacles)
            fk = fk or jax.jit(PandaKinematics.from_model(checkers[key].model).fk)
        c = checkers[key]
        c.set_in_hand(p.in_hand)
        for q in (p.start, p.goal):
            assert c.within_limits(q) and not c.in_collision(q), p.name
        if p.in_hand is not None:
            sizes = [
                v for k, v in p.in_hand.items() if k in ("half_extents", "radius", "half_length")
            ]
            flat = np.ravel(np.hstack(sizes)) * 2
            assert 0.03 <= flat.max() <= 0.3
        if "_tight" in p.name:
            tcp = np.asarray(fk(np.asarray(p.goal, np.float32))[0], float)
            assert any(r.contains(tcp, tol=0.02) for r in regions), p.name
    c = next(iter(checkers.values()))
    assert c.robot_meshes > 0  # mesh robot geometry was used for the checks


def test_problem_types_decided_first_and_kept(problems, scenes):
    from envs_mjx.assets.scenes import problem_type, problem_types

    # 40 seed-decided types at the thesis ratios: 0.5 +- 0.15 tight and in hand, and a
    # prefix of n types is the n = k draw (retries cannot shift them).
    t = problem_types(40, seed=11)
    assert t.shape == (40, 2) and np.all(np.abs(t.mean(0) - 0.5) <= 0.15), t.mean(0)
    np.testing.assert_array_equal(problem_types(6, seed=11), t[:6])
    # Sampled problems have exactly their decided type (no fall back to free goals).
    for sc in (scenes[2], scenes[5]):
        want = problem_types(6, sc.seed)
        for p in [p for p in problems if p.name.startswith(f"scene{sc.seed}_")]:
            tight, held = want[int(p.name.split("_")[1])]
            assert problem_type(p) == ("tight" if tight else "free") + ("_inhand" if held else "")


def test_checker_detects_collision(scenes):
    sc = scenes[0]
    # A box around the whole arm at the zero configuration.
    c = CollisionChecker(
        sc.obstacles()
        + [
            {
                "type": "box",
                "position": [0.0, 0.0, 0.6],
                "quaternion_wxyz": [1.0, 0, 0, 0],
                "half_extents": [0.05, 0.05, 0.05],
            }
        ]
    )
    assert c.in_collision(np.zeros(7))


# ----------------------------------------------------------------------------- JSON


def test_json_round_trip(tmp_path, problems, scenes):
    path = tmp_path / "sub" / "problems.json"
    extra = Problem(
        "shapes",
        tuple([0.1] * 7),
        tuple([-0.2] * 7),
        (
            {
                "type": "cylinder",
                "position": [0.5, 0.1, 0.2],
                "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
                "radius": 0.05,
                "half_length": 0.1,
            },
            {"type": "sphere", "position": [0.4, -0.2, 0.3], "radius": 0.07},
            {
                "type": "mesh",
                "path": "meshes/a.obj",
                "position": [0.3, 0.0, 0.1],
                "quaternion_wxyz": [0.0, 1.0, 0.0, 0.0],
                "scale": [1.0, 2.0, 0.5],
            },
        ),
        {"type": "sphere", "position": [0.0, 0.0, 0.1], "radius": 0.02},
    )
    probs = list(problems) + [extra]
    write_problems(path, probs)
    assert [p.name for p in path.parent.iterdir()] == ["problems.json"]  # no temp left
    back = load_problems(path)
    assert back == probs
    text = path.read_text()
    write_problems(path, back)
    assert path.read_text() == text
    # Scene obstacles with convex-mesh parts written to files load too.
    obs = scenes[2].obstacles(mesh_dir=tmp_path / "meshes")
    write_problems(tmp_path / "m.json", [Problem("m", (0.0,) * 7, (0.0,) * 7, tuple(obs))])
    assert load_problems(tmp_path / "m.json")[0].obstacles == tuple(obs)


def _good() -> dict:
    return {
        "name": "p0",
        "start": [0.0] * 7,
        "goal": [0.1] * 7,
        "obstacles": [
            {
                "type": "box",
                "position": [0.5, 0, 0.2],
                "quaternion_wxyz": [1.0, 0, 0, 0],
                "half_extents": [0.1, 0.1, 0.1],
            }
        ],
        "in_hand": None,
    }


BAD = [
    (lambda d: d.pop("start"), "'start'"),
    (lambda d: d.update(goal=[0.0] * 6), "'goal'"),
    (lambda d: d.update(goal=[0.0] * 6 + [float("nan")]), "'goal'"),
    (lambda d: d.update(start=[True] * 7), "'start'"),
    (lambda d: d.update(name=""), "'name'"),
    (lambda d: d.update(extra=1), "'extra'"),
    (lambda d: d["obstacles"][0].update(type="cone"), "'obstacles[0].type'"),
    (
        lambda d: d["obstacles"][0].update(half_extents=[0.1, -0.1, 0.1]),
        "'obstacles[0].half_extents'",
    ),
    (
        lambda d: d["obstacles"][0].update(quaternion_wxyz=[1.0, 1.0, 0, 0]),
        "'obstacles[0].quaternion_wxyz'",
    ),
    (lambda d: d["obstacles"][0].pop("position"), "'obstacles[0].position'"),
    (
        lambda d: d["obstacles"].append({"type": "sphere", "position": [0, 0, 0], "radius": 0}),
        "'obstacles[1].radius'",
    ),
    (
        lambda d: d.update(
            in_hand={
                "type": "cylinder",
                "position": [0, 0, 0.1],
                "quaternion_wxyz": [1, 0, 0, 0],
                "radius": 0.02,
            }
        ),
        "'in_hand.half_length'",
    ),
    (lambda d: d.update(obstacles={}), "'obstacles'"),
]


@pytest.mark.parametrize("case", range(len(BAD)))
def test_malformed_input_names_problem_and_field(tmp_path, case):
    edit, field_name = BAD[case]
    good, bad = _good(), _good()
    bad["name"] = "broken"
    edit(bad)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"problems": [good, bad]}))
    with pytest.raises(ValueError) as e:
        load_problems(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert "problem 1" in msg and field_name in msg, msg
    if field_name != "'name'":
        assert "'broken'" in msg, msg


def test_malformed_top_level(tmp_path):
    path = tmp_path / "bad.json"
    for body in ("[]", '{"problem": []}', "{not json"):
        path.write_text(body)
        with pytest.raises(ValueError, match="bad.json") as e:
            load_problems(path)
        assert "\n" not in str(e.value)


def test_write_rejects_invalid(tmp_path):
    p = Problem("x", (0.0,) * 6, (0.0,) * 7, ())
    with pytest.raises(ValueError, match=r"problem 0 \('x'\).*'start'"):
        write_problems(tmp_path / "x.json", [p])
    assert not list(tmp_path.iterdir())


def test_problem_config_validates():
    from envs_mjx.core.config import ConfigError, validate

    with pytest.raises(ConfigError, match="tight_space_ratio"):
        validate(ProblemConfig(tight_space_ratio=1.5))


def test_set_in_hand_matches_compiled(scenes):
    """Swapping the held primitive in place agrees with compiling it in."""
    sc = scenes[2]
    obs = sc.obstacles()
    shared = CollisionChecker(obs)
    rng = np.random.default_rng(0)
    shapes = [
        {
            "type": "box",
            "position": [0.0, 0.0, 0.12],
            "quaternion_wxyz": [1.0, 0, 0, 0],
            "half_extents": [0.12, 0.05, 0.08],
        },
        {"type": "sphere", "position": [0.02, 0.0, 0.13], "radius": 0.14},
    ]
    for shape in shapes:
        own = CollisionChecker(obs, shape)
        shared.set_in_hand(shape)
        qs = rng.uniform(own.lower, own.upper, (150, 7))
        a = [own.in_collision(q) for q in qs]
        b = [shared.in_collision(q) for q in qs]
        assert a == b
    shared.set_in_hand(None)


def test_checker_self_collision():
    from envs_mjx.robots.panda.model import MENAGERIE_HOME

    c = CollisionChecker([])
    assert not c.in_collision(MENAGERIE_HOME)
    # Elbow fully bent with the wrist folded back: the hand hits link5 / the upper arm.
    q = np.array([0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    assert c.in_collision(q)
    assert not CollisionChecker([], self_collision=False).in_collision(q)


def test_mesh_folder_objects(tmp_path):
    import trimesh

    trimesh.creation.box([0.1, 0.2, 0.05]).export(str(tmp_path / "a_box.obj"))
    trimesh.creation.icosphere(radius=0.08, subdivisions=1).export(str(tmp_path / "b_ball.obj"))
    cfg = SceneConfig(
        mesh_folder=str(tmp_path),
        num_objects_on_table_range=(5, 5),
        num_objects_per_asset_range=(3, 3),
    )
    sc = generate_scene(1, cfg)
    assert sc.objects and all(o.asset.family == "mesh" for o in sc.objects)
    for o in sc.objects:
        assert cfg.object_min_size <= o.asset.extents.max() <= cfg.object_scale_range[1] + 1e-9
    m = sc.to_mj_model(with_robot=False)
    assert m.nbody >= 1 + len(sc.objects)
