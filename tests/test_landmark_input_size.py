"""A landmark model's input size is its own (its contract's shape: the shipped one 128 px,
a 256 px one trained by ``STREET2SAT_LM_PX=256``, a user's anything): every consumer feeds it images at that size and gets class
maps at MAP_PX, the size landmarks_seen and the metric judge (``LandmarkModel``'s one resize)."""
import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")


def _tiny_model(tmp_path, px):
    """A random LandmarkUNet exported at ``px`` with the trainer's contract (the shipped classes)."""
    from street2gis.models.export import export_onnx
    from street2gis.models.street2sat_data import LANDMARK_CLASSES
    from street2gis.models.street2sat_nets import LandmarkUNet
    from street2gis.models.train_landmarks import landmark_contract
    torch.manual_seed(px)
    net = LandmarkUNet(len(LANDMARK_CLASSES), width=4, refine=4).eval()
    with torch.no_grad():            # the head's last conv starts at zero: make the maps depend on the image
        net.refine[-1].weight.normal_(0, 1.0)
        net.head.bias[1:] += 2.0
    path = tmp_path / f"lm{px}.onnx"
    export_onnx(net, example_inputs=[torch.zeros(1, 3, px, px)], path=path,
                contract=landmark_contract(f"test, {px} px", LANDMARK_CLASSES, px))
    return path, net


@pytest.mark.parametrize("px", [128, 256, 96])
def test_a_model_of_any_input_size_gives_maps_at_map_px(tmp_path, px):
    from street2gis.algorithms.street2sat.landmarks import MAP_PX, fit_images, fit_maps
    from street2gis.algorithms.street2sat.models import LandmarkModel
    path, net = _tiny_model(tmp_path, px)
    model = LandmarkModel(path)
    assert model.input_px == px
    rng = np.random.default_rng(0)
    big = rng.integers(0, 256, (2, 256, 256, 3), dtype=np.uint8)
    for street in (big, fit_images(big, 128)):
        prob = model.probabilities(street)
        assert prob.shape == (2, len(model.classes), MAP_PX, MAP_PX)
        assert np.allclose(prob.sum(1), 1, atol=1e-4)
        cmap = model(street)
        assert cmap.shape == (2, MAP_PX, MAP_PX) and cmap.dtype == np.uint8
        assert np.array_equal(cmap, prob.argmax(1))
    # the one resize: the input fitted to the model, its softmax brought back to MAP_PX
    x = fit_images(big, px).astype(np.float32).transpose(0, 3, 1, 2) / 127.5 - 1
    with torch.no_grad():
        ref = fit_maps(torch.softmax(net(torch.from_numpy(x)), 1).numpy(), MAP_PX)
    assert np.allclose(model.probabilities(big), ref, atol=1e-4)
    assert model.probabilities(big, px=64).shape[-2:] == (64, 64)



def test_the_mirror_mean_is_symmetric_and_the_mean_of_both_passes(tmp_path):
    """``flip``: the mean of the image's and its mirror image's probabilities, flipped back; so a
    mirrored image gets exactly the mirrored maps, which the plain net does not."""
    from street2gis.algorithms.street2sat.models import LandmarkModel
    path, _ = _tiny_model(tmp_path, 128)
    plain, mirrored = LandmarkModel(path), LandmarkModel(path, flip=True)
    street = np.random.default_rng(3).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    flipped = np.ascontiguousarray(street[:, :, ::-1])
    a, b = mirrored.probabilities(street), mirrored.probabilities(flipped)
    assert np.allclose(a, b[:, :, :, ::-1], atol=1e-5)
    assert not np.allclose(plain.probabilities(street), plain.probabilities(flipped)[:, :, :, ::-1], atol=1e-3)
    assert np.allclose(a, 0.5 * (plain.probabilities(street) + plain.probabilities(flipped)[:, :, :, ::-1]), atol=1e-5)
    assert np.array_equal(mirrored(street), a.argmax(1))

def test_fit_images_and_maps():
    from street2gis.algorithms.street2sat.landmarks import fit_images, fit_maps
    from street2gis.algorithms.street2sat.views import street_input
    rng = np.random.default_rng(1)
    big = rng.integers(0, 256, (3, 256, 256, 3), dtype=np.uint8)
    # a 128 px model sees a 256 px render as the generator's input always did
    assert np.array_equal(fit_images(big, 128), np.stack([street_input(b) for b in big]))
    assert fit_images(big, 256) is big
    p = rng.random((2, 31, 256, 256)).astype(np.float32)
    assert np.allclose(fit_maps(p, 128), p.reshape(2, 31, 128, 2, 128, 2).mean((3, 5)))
    assert fit_maps(p, 100).shape == (2, 31, 100, 100) and fit_maps(p, 300).shape == (2, 31, 300, 300)


def test_generate_views_with_a_landmark_model_of_another_size(tmp_path):
    """frames.generate_views (the path of build_tilemap, localize, the thesis method and the
    scaling tasks) reads each image at the landmark model's own size and lists the classes seen
    on the MAP_PX map, for a 128 px and a 256 px model alike."""
    from street2gis.algorithms.camera.images import read_rgb
    from street2gis.algorithms.street2sat.frames import generate_views
    from street2gis.algorithms.street2sat.landmarks import landmarks_seen
    from street2gis.algorithms.street2sat.models import Generator, LandmarkModel
    rng = np.random.default_rng(2)
    paths = []
    for i in range(3):
        img = cv2.GaussianBlur(rng.integers(0, 256, (256, 256, 3), dtype=np.uint8), (0, 0), 6)
        paths.append(tmp_path / f"{i:03d}.png")
        cv2.imwrite(str(paths[-1]), img)
    gen = Generator()
    for px in (128, 256):
        lm = LandmarkModel(_tiny_model(tmp_path, px)[0])
        out = generate_views(paths, generator=gen, landmarks=lm)
        assert out.ok.all() and out.views.shape == (3, gen.px, gen.px, 3)
        want = [landmarks_seen(lm(read_rgb(p, lm.input_px)[None])[0]) for p in paths]
        assert out.seen == want
        assert any(out.seen)     # the maps are not empty: landmarks_seen judged them
