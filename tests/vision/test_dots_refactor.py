"""measure_dot and the full-frame search against stored expectations.

The expectations were recorded from the dot tracker as it was before its split into stage
functions (measure_dot as one function): every reason string must stay the same and every
measured dot's fields with it. Frames: the webcam camera and the screen target rendered at
fixed poses (clean, noisy, blurred, a dot cut by the image edge, a second blob beside a dot,
a bar across or through a dot, a shadow edge beside a dot, a light spot in a dot, a dark
speck, strongly tilted), windows around the dots' projections (tracking size, tight, shifted,
beside, partly outside the image); a default and a tightened DotParams.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from smvs_cli.config import load_target
from smvs_cli.core.spatial import homogeneous, thetau_to_rotation
from smvs_cli.vision.camera import load_intrinsics
from smvs_cli.vision.dots import DotParams, DotTracker, measure_dot
from smvs_cli.vision.render import RenderOptions, SyntheticCamera

CAMERA = load_intrinsics("webcam")
TARGET = load_target("screen_square")
REF_XY = np.asarray(TARGET.points_m)[:, :2]
PARAMS = {
    "default": DotParams(),
    # tight limits: the area, shape and background-ring checks decide
    "tight": DotParams(
        min_area_px=30.0,
        max_area_px=1000.0,
        fill_tolerance=0.06,
        ring_tolerance=0.03,
        min_axis_ratio=0.7,
        min_contrast=60.0,
    ),
}


def _pose(tilt_deg: float, roll_deg: float, x: float, y: float, z: float) -> np.ndarray:
    """Target pose in the camera frame: tilt about the target x axis, roll about its normal
    (deg), position x, y, z (m)."""
    R = thetau_to_rotation(np.radians(tilt_deg) * np.array([1.0, 0.0, 0.0])) @ (
        thetau_to_rotation(np.radians(roll_deg) * np.array([0.0, 0.0, 1.0]))
    )
    return homogeneous(R, [x, y, z])


# scenario: (pose, render options)
SCENARIOS = {
    "clean": (_pose(10.0, 5.0, 0.01, -0.01, 0.5), RenderOptions()),
    "noisy": (_pose(25.0, -12.0, -0.02, 0.01, 0.6), RenderOptions(noise_sigma=6.0)),
    "blurred": (_pose(0.0, 20.0, 0.0, 0.0, 0.45), RenderOptions(blur_sigma_px=2.0)),
    "far": (_pose(0.0, 0.0, 0.0, 0.0, 2.5), RenderOptions(noise_sigma=2.0)),
    "tilted": (_pose(72.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "image_edge": (_pose(0.0, 0.0, 0.142, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "two_blobs": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "occluded": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "dark_bar": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "shadow": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "highlight": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
    "speck": (_pose(5.0, 0.0, 0.0, 0.0, 0.5), RenderOptions(noise_sigma=2.0)),
}


def _project(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projections (n, 2) px of the target points and the dots' radii (px)."""
    c = np.asarray(TARGET.points_m) @ T[:3, :3].T + T[:3, 3]
    u = CAMERA.fx_px * c[:, 0] / c[:, 2] + CAMERA.u0_px
    v = CAMERA.fy_px * c[:, 1] / c[:, 2] + CAMERA.v0_px
    return np.stack([u, v], -1), 0.5 * TARGET.dot_diameter_m * CAMERA.fx_px / c[:, 2]


@functools.cache
def frame(scenario: str) -> np.ndarray:
    T, opt = SCENARIOS[scenario]
    img = SyntheticCamera(CAMERA, TARGET, opt, seed=7).render(T).copy()
    uv, r = _project(T)
    c = (round(float(uv[0, 0])), round(float(uv[0, 1])))
    rk = float(r[0])
    if scenario == "two_blobs":  # a dark disc beside dot 1
        cv2.circle(img, (c[0] + round(2.5 * rk), c[1]), round(0.6 * rk), 40, -1)
    elif scenario == "occluded":  # a light bar across dot 1
        cv2.line(img, (c[0] - round(2 * rk), c[1] - 3), (c[0] + round(2 * rk), c[1] + 3), 210, 3)
    elif scenario == "dark_bar":  # a dark bar through dot 1, beyond it on both sides
        cv2.line(img, (c[0] - round(2 * rk), c[1] - 3), (c[0] + round(2 * rk), c[1] + 3), 40, 3)
    elif scenario == "shadow":  # darker below a line just under dot 1
        row = c[1] + round(1.2 * rk)
        img[row:, :] = (img[row:, :] * 0.6).astype(np.uint8)
    elif scenario == "highlight":  # a light spot in dot 1: a ring, no ellipse
        cv2.circle(img, c, round(0.5 * rk), 210, -1)
    elif scenario == "speck":  # a 3 x 3 px dark speck at the target's centre
        ou, ov = (round(float(x)) for x in uv.mean(axis=0))
        img[ov - 1 : ov + 2, ou - 1 : ou + 2] = 40
    return img


def windows(scenario: str) -> list[tuple[int, int, int, int]]:
    """Windows (r0, r1, c0, c1) around each dot's projection."""
    uv, r = _project(SCENARIOS[scenario][0])
    out = []
    for (u, v), rk in zip(uv, r, strict=True):
        cu, cv_ = round(float(u)), round(float(v))
        hs = int(np.ceil(rk + 4 + 20))  # the tracking window
        t = int(np.ceil(rk)) + 1  # tight: the dot reaches its border
        out.append((cv_ - hs, cv_ + hs + 1, cu - hs, cu + hs + 1))
        out.append((cv_ - t, cv_ + t + 1, cu - t, cu + t + 1))
        out.append((cv_ - hs + 7, cv_ + hs + 8, cu - hs - 5, cu + hs - 4))  # shifted
        out.append((cv_ - hs, cv_ + hs + 1, cu + hs - 2, cu + 3 * hs))  # beside: no dot
    ou, ov = (round(float(x)) for x in uv.mean(axis=0))  # the target's centre: no dot
    out.append((ov - 15, ov + 16, ou - 15, ou + 16))
    out.append((-30, 3, -30, 40))  # mostly outside the image
    return out


# (scenario, params, window, reason, recorded u, v px, area px^2, a, b px, background, level grey,
#  sxx, syy, sxy px^2 or None)
CASES = [
    (
        "clean",
        "default",
        (56, 143, 168, 255),
        "",
        (
            211.30754334093413,
            99.26067294369224,
            1078.3176470588235,
            18.782857321941087,
            18.252756646648205,
            210.0,
            40.0,
            84.2797326388081,
            87.20998095573093,
            1.9687299826110003,
        ),
    ),
    ("clean", "default", (56, 143, 252, 340), "no contrast", None),
    ("clean", "default", (78, 165, 500, 588), "no contrast", None),
    ("clean", "default", (-30, 3, -30, 40), "window outside the image", None),
    ("clean", "tight", (56, 143, 168, 255), "dot area 1077 px^2 out of range", None),
    ("clean", "tight", (79, 120, 191, 232), "dot area 1077 px^2 out of range", None),
    (
        "clean",
        "tight",
        (316, 401, 388, 473),
        "",
        (
            430.0973953857341,
            357.92416870496464,
            889.8235294117645,
            17.305028479682328,
            16.443584502859448,
            210.00000000000003,
            40.0,
            74.2932212763189,
            68.17064922000509,
            -1.958308935032973,
        ),
    ),
    ("clean", "tight", (-30, 3, -30, 40), "window outside the image", None),
    (
        "noisy",
        "default",
        (146, 227, 120, 201),
        "",
        (
            160.08596163437645,
            185.6822548527332,
            711.983268466373,
            15.827967640404452,
            14.19684679894351,
            210.16315789473683,
            39.5271186440678,
            60.108435185259424,
            52.91031947933134,
            4.952045999887606,
        ),
    ),
    (
        "noisy",
        "tight",
        (146, 227, 120, 201),
        "",
        (
            160.08596163437645,
            185.6822548527332,
            711.983268466373,
            15.827967640404452,
            14.19684679894351,
            210.16315789473683,
            39.5271186440678,
            60.108435185259424,
            52.91031947933134,
            4.952045999887606,
        ),
    ),
    (
        "blurred",
        "default",
        (31, 120, 186, 275),
        "",
        (
            229.83353969483494,
            75.15802392782818,
            1259.7509788057748,
            19.686680276278324,
            19.59423367726689,
            209.15845824411136,
            45.8122641509434,
            96.43742171246824,
            96.43742171246824,
            -0.45392336263325184,
        ),
    ),
    ("far", "default", (195, 252, 258, 315), "ambiguous: 2 blobs in one window", None),
    ("far", "default", (218, 229, 281, 292), "no background around the dot", None),
    (
        "far",
        "default",
        (202, 259, 253, 310),
        "",
        (
            285.84363230583955,
            222.87581355918002,
            39.516535979477155,
            3.675531689679855,
            3.343574012862162,
            210.0963855421687,
            39.53333333333333,
            3.0861275476660035,
            3.0861275476660035,
            0.2912557527942087,
        ),
    ),
    ("far", "default", (195, 252, 312, 370), "ambiguous: 2 blobs in one window", None),
    ("far", "default", (218, 229, 329, 340), "no background around the dot", None),
    ("far", "default", (195, 252, 360, 418), "dot at the window edge", None),
    ("far", "default", (243, 300, 360, 418), "dot at the window edge", None),
    (
        "far",
        "tight",
        (202, 259, 253, 310),
        "",
        (
            285.84363230583955,
            222.87581355918002,
            39.516535979477155,
            3.675531689679855,
            3.343574012862162,
            210.0963855421687,
            39.53333333333333,
            3.0861275476660035,
            3.0861275476660035,
            0.2912557527942087,
        ),
    ),
    (
        "tilted",
        "default",
        (157, 250, 120, 213),
        "",
        (
            165.88335337470298,
            202.29900879993818,
            519.6631840883067,
            21.586633333705503,
            7.653728179190358,
            209.96113989637306,
            40.04938271604938,
            115.83761569046739,
            15.302957740727145,
            8.160379564970428,
        ),
    ),
    ("tilted", "default", (262, 297, 397, 432), "dot too elongated (b/a = 0.25)", None),
    ("tilted", "default", (262, 297, 189, 224), "dot too elongated (b/a = 0.25)", None),
    (
        "image_edge",
        "default",
        (84, 169, 349, 434),
        "",
        (
            390.9522942277208,
            126.33059429561979,
            989.594033915497,
            17.771312540956306,
            17.69517151287411,
            209.94883720930233,
            39.932941176470585,
            78.4163115278074,
            78.81834954678821,
            -0.2711751544853976,
        ),
    ),
    ("image_edge", "default", (84, 169, 590, 675), "dot cut by the image edge", None),
    ("image_edge", "default", (107, 146, 613, 652), "dot cut by the image edge", None),
    (
        "image_edge",
        "tight",
        (84, 169, 349, 434),
        "",
        (
            390.9522942277208,
            126.33059429561979,
            989.594033915497,
            17.771312540956306,
            17.69517151287411,
            209.94883720930233,
            39.932941176470585,
            78.4163115278074,
            78.81834954678821,
            -0.2711751544853976,
        ),
    ),
    (
        "two_blobs",
        "default",
        (105, 146, 167, 208),
        "",
        (
            187.47161983241224,
            124.9315396253696,
            1031.241685825617,
            18.363926930720986,
            17.94001183775661,
            210.06849315068493,
            40.06382978723404,
            81.61571098508713,
            83.1537482788396,
            1.763327032136101,
        ),
    ),
    (
        "two_blobs",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.9590964134933,
            365.4067071658409,
            942.6992600304529,
            17.53439272831742,
            17.080346669974627,
            209.85849056603772,
            40.0545229244114,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    (
        "occluded",
        "default",
        (82, 169, 390, 477),
        "",
        (
            432.52853690771667,
            124.9393545210059,
            1030.8843464308966,
            18.363926930721,
            17.940011837756625,
            210.00228310502283,
            39.98656215005599,
            81.61571098508725,
            83.15374827883971,
            -1.763327032136101,
        ),
    ),
    (
        "occluded",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.9590964134933,
            365.4067071658409,
            942.6992600304529,
            17.53439272831742,
            17.080346669974627,
            209.85849056603772,
            40.0545229244114,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    (
        "dark_bar",
        "default",
        (82, 169, 144, 231),
        "",
        (
            187.34425780221224,
            124.93606079557395,
            1221.986144003137,
            27.85253538942986,
            16.766073918669203,
            210.00814332247558,
            40.07121364092277,
            192.7599473552687,
            71.45629321116193,
            12.027155351936628,
        ),
    ),
    (
        "dark_bar",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.9590964134933,
            365.4067071658409,
            942.6992600304529,
            17.53439272831742,
            17.080346669974627,
            209.85849056603772,
            40.0545229244114,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    ("shadow", "default", (82, 169, 144, 231), "background around the dot is not uniform", None),
    (
        "shadow",
        "default",
        (105, 146, 167, 208),
        "",
        (
            187.47161983241224,
            124.9315396253696,
            1031.241685825617,
            18.363926930720986,
            17.94001183775661,
            210.06849315068493,
            40.06382978723404,
            81.61571098508713,
            83.1537482788396,
            1.763327032136101,
        ),
    ),
    ("shadow", "default", (89, 176, 139, 226), "background around the dot is not uniform", None),
    (
        "shadow",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.96198079339524,
            365.4078640990774,
            942.58089368865,
            17.53439272831742,
            17.080346669974627,
            125.49764150943396,
            23.646840148698885,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    ("highlight", "default", (82, 169, 144, 231), "blob is not an ellipse (fill 0.61)", None),
    ("highlight", "default", (105, 146, 167, 208), "blob is not an ellipse (fill 0.61)", None),
    (
        "highlight",
        "default",
        (82, 169, 390, 477),
        "",
        (
            432.52853690771667,
            124.9393545210059,
            1030.8843464308966,
            18.363926930721,
            17.940011837756625,
            210.00228310502283,
            39.98656215005599,
            81.61571098508725,
            83.15374827883971,
            -1.763327032136101,
        ),
    ),
    (
        "highlight",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.9590964134933,
            365.4067071658409,
            942.6992600304529,
            17.53439272831742,
            17.080346669974627,
            209.85849056603772,
            40.0545229244114,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    (
        "speck",
        "default",
        (82, 169, 144, 231),
        "",
        (
            187.47372720231363,
            124.92867763886694,
            1030.9672597042816,
            18.36392693072101,
            17.940011837756614,
            209.97031963470317,
            40.06382978723404,
            81.61571098508725,
            83.15374827883971,
            1.7633270321362136,
        ),
    ),
    ("speck", "default", (230, 261, 295, 326), "no dot", None),
    (
        "speck",
        "tight",
        (323, 408, 387, 472),
        "",
        (
            428.9590964134933,
            365.4067071658409,
            942.6992600304529,
            17.53439272831742,
            17.080346669974627,
            209.85849056603772,
            40.0545229244114,
            76.43818896170558,
            73.36010371764047,
            -1.2210425746006848,
        ),
    ),
    ("speck", "tight", (230, 261, 295, 326), "no dot", None),
]

# (scenario, reason of the first full search, recorded points px in target order or None)
SEARCHES = [
    (
        "clean",
        "",
        [
            [211.30754334093413, 99.26067294369224],
            [458.9826262424676, 121.32992399674035],
            [430.0973953857341, 357.92416870496464],
            [196.46851170514114, 338.3022954449256],
        ],
    ),
    (
        "noisy",
        "",
        [
            [160.08596163437645, 185.6822548527332],
            [367.9100133009817, 143.21087997301473],
            [401.406943053358, 325.31474379032187],
            [215.58970816711647, 358.89276598460555],
        ],
    ),
    (
        "blurred",
        "",
        [
            [229.83353969483494, 75.15802392782818],
            [481.91828164370935, 166.86898728366194],
            [390.16646030516506, 418.8419760721718],
            [138.08171835629065, 327.1310127163381],
        ],
    ),
    (
        "far",
        "",
        [
            [285.84363230583955, 222.87581355918002],
            [334.11472385200864, 222.8693034934522],
            [334.1574851060662, 271.1231460485772],
            [285.8693294674688, 271.10405517267066],
        ],
    ),
    ("tilted", "found 2 dots, expected 4", None),
    ("image_edge", "found 2 dots, expected 4", None),
    ("two_blobs", "found 5 dots, expected 4", None),
    ("occluded", "found 3 dots, expected 4", None),
    (
        "dark_bar",
        "",
        [
            [187.3442795773803, 124.93605620111963],
            [432.52853690771667, 124.9393545210059],
            [428.9590964134933, 365.4067071658409],
            [191.03607594198172, 365.4135393297777],
        ],
    ),
    ("shadow", "found 0 dots, expected 4", None),
    ("highlight", "found 3 dots, expected 4", None),
    (
        "speck",
        "",
        [
            [187.47372720231363, 124.92867763886694],
            [432.52853690771667, 124.9393545210059],
            [428.9590964134933, 365.4067071658409],
            [191.03607594198172, 365.4135393297777],
        ],
    ),
]


@pytest.mark.parametrize(("scenario", "params", "window", "reason", "expected"), CASES)
def test_measure_dot_as_recorded(scenario, params, window, reason, expected):
    r0, r1, c0, c1 = window
    dot, why = measure_dot(frame(scenario), r0, r1, c0, c1, PARAMS[params])
    assert why == reason
    if expected is None:
        assert dot is None
    else:
        assert dot is not None
        got = (dot.u, dot.v, dot.area_px, dot.a_px, dot.b_px, dot.background, dot.level)
        # px, px^2, grey levels: the recorded values to 1e-9 (the split changed no operation)
        np.testing.assert_allclose(got + dot.cov_px2, expected, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize(("scenario", "reason", "expected_px"), SEARCHES)
def test_full_search_as_recorded(scenario, reason, expected_px):
    det = DotTracker(REF_XY).update(frame(scenario))
    assert det.full_search
    assert det.reason == reason
    assert det.ok == (expected_px is not None)
    if expected_px is not None:
        assert det.points is not None
        np.testing.assert_allclose(det.points, expected_px, rtol=0.0, atol=1e-9)  # px
