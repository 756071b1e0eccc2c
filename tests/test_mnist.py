"""MNIST bandit: data loading and checks, LeNet, the three learners, counting, end to end."""

import dataclasses
import gzip
import hashlib
import http.server
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from actionspace import data
from actionspace.cli import main
from actionspace.config import ConfigError
from actionspace.estimators import ARS, CategoricalReinforce
from actionspace.estimators.action import ReinforceParams
from actionspace.estimators.parameter import ARSParams, BanditPolicy
from actionspace.experiments.bandit import run_config
from actionspace.experiments.mnist import mnist_config
from actionspace.methods import get_method
from actionspace.problems.mnist import (
    LAYERS,
    MNIST,
    N_PARAMS,
    MNISTProtocol,
    dropout_mask,
    lenet_apply,
    lenet_init,
    unravel,
)
from actionspace.train import samples_per_update

# --- data ------------------------------------------------------------------------------


def small_mnist(tmp_path, n_train=30, n_test=20, gz=True, layout=""):
    rng = np.random.default_rng(0)
    d = tmp_path / layout if layout else tmp_path
    d.mkdir(parents=True, exist_ok=True)
    ext = ".gz" if gz else ""
    arrays = {
        "train-images-idx3-ubyte": rng.integers(0, 256, (n_train, 28, 28)),
        "train-labels-idx1-ubyte": rng.integers(0, 10, n_train),
        "t10k-images-idx3-ubyte": rng.integers(0, 256, (n_test, 28, 28)),
        "t10k-labels-idx1-ubyte": rng.integers(0, 10, n_test),
    }
    for name, a in arrays.items():
        data.write_idx(d / f"{name}{ext}", a)
    return arrays


@pytest.mark.parametrize("gz,layout", [(True, ""), (False, ""), (True, "MNIST/raw")])
def test_idx_loader_reads_generated_files(tmp_path, gz, layout):
    arrays = small_mnist(tmp_path, gz=gz, layout=layout)
    d = data.load_idx_dir(tmp_path)
    np.testing.assert_array_equal(d.train_x, arrays["train-images-idx3-ubyte"].reshape(30, 784))
    np.testing.assert_array_equal(d.test_y, arrays["t10k-labels-idx1-ubyte"])
    assert d.train_x.dtype == np.uint8 and d.train_y.dtype == np.int32
    assert d.source.startswith("idx-")


def test_idx_loader_names_what_is_wrong(tmp_path):
    small_mnist(tmp_path, gz=False)
    img = tmp_path / "train-images-idx3-ubyte"
    good = img.read_bytes()
    img.write_bytes(good[:-100])  # truncated
    with pytest.raises(data.DataError, match="truncated"):
        data.load_idx_dir(tmp_path)
    img.write_bytes(b"\x00\x00\x08\x01" + good[4:])  # labels' magic on an image file
    with pytest.raises(data.DataError, match="magic number"):
        data.load_idx_dir(tmp_path)
    img.write_bytes(good)
    data.write_idx(tmp_path / "train-labels-idx1-ubyte", np.zeros(29))  # 30 images, 29 labels
    with pytest.raises(data.DataError, match="30 images but 29 labels"):
        data.load_idx_dir(tmp_path)
    (tmp_path / "t10k-images-idx3-ubyte").unlink()
    with pytest.raises(data.DataError, match="not found"):
        data.load_idx_dir(tmp_path)
    # a file that claims the official count must carry the official digest
    data.write_idx(tmp_path / "t10k-labels-idx1-ubyte", np.zeros(10000))
    with pytest.raises(data.DataError, match="SHA-256"):
        data.read_idx(tmp_path / "t10k-labels-idx1-ubyte")
    bad_gz = tmp_path / "x" / "train-labels-idx1-ubyte.gz"
    bad_gz.parent.mkdir()
    bad_gz.write_bytes(gzip.compress(b"\x00\x00\x08\x01" + b"\x00" * 50)[:-9])
    with pytest.raises(data.DataError, match="cannot be read"):
        data.read_idx(bad_gz)


def test_download_from_a_local_server(tmp_path, monkeypatch):
    served = tmp_path / "served"
    arrays = small_mnist(served)
    # a download must have the official digests: these small files are made "official"
    # here, so the mechanics (fetch, check, rename) are tested without the real data
    official = {}
    for name, spec in data.IDX_FILES.items():
        raw = gzip.open(served / f"{name}.gz").read()
        official[name] = spec[:4] + (hashlib.sha256(raw).hexdigest(),)
    monkeypatch.setattr(data, "IDX_FILES", official)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(served), **k)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{srv.server_address[1]}/"
        dest = tmp_path / "dest"
        assert main(["data", "mnist", "--download", str(dest), "--url", url]) == 0
        d = data.load_idx_dir(dest)
        np.testing.assert_array_equal(d.train_y, arrays["train-labels-idx1-ubyte"])
        assert not list(dest.glob(".*part"))
        # a missing file on the server is a clear error, and leaves no partial file behind
        (served / "t10k-labels-idx1-ubyte.gz").unlink()
        with pytest.raises(ConfigError, match="failed"):
            data.download(tmp_path / "dest2", base_url=url)
        assert not list((tmp_path / "dest2").glob(".*part"))
    finally:
        srv.shutdown()


def test_builtin_subset_is_real_mnist_split_stratified_and_deterministic():
    d = data.load_builtin()
    assert d.train_x.shape == (4000, 784) and d.test_x.shape == (1000, 784)
    assert np.bincount(d.train_y).tolist() == [400] * 10
    assert np.bincount(d.test_y).tolist() == [100] * 10
    assert d.train_x.max() == 255 and d.train_x.dtype == np.uint8
    # deterministic and disjoint
    full = pd.read_csv(data.builtin_path(), header=None).to_numpy()
    tr, te = data.stratified_split(full[:, -1])
    assert len(np.intersect1d(tr, te)) == 0 and len(tr) + len(te) == 5000
    np.testing.assert_array_equal(full[tr, :784], d.train_x)


# --- the model -------------------------------------------------------------------------


def reference_lenet(p, x):
    """The same network with XLA's own convolution in PyTorch's NCHW layout."""
    def conv(h, layer):
        w = jnp.transpose(layer["w"], (3, 2, 0, 1))  # HWIO -> OIHW
        y = jax.lax.conv_general_dilated(h, w, (1, 1), "VALID",
                                         dimension_numbers=("NCHW", "OIHW", "NCHW"))
        y = y + layer["b"][None, :, None, None]
        b, c, hh, ww = y.shape
        return jax.nn.relu(y.reshape(b, c, hh // 2, 2, ww // 2, 2).max(axis=(3, 5)))

    h = conv(x.reshape(-1, 1, 28, 28), p["conv1"])
    h = conv(h, p["conv2"])
    h = jnp.transpose(h, (0, 2, 3, 1)).reshape(h.shape[0], -1)  # our flatten order is HWC
    h = jax.nn.relu(h @ p["fc1"]["w"] + p["fc1"]["b"])
    return h @ p["fc2"]["w"] + p["fc2"]["b"]


def test_lenet_has_21840_parameters_the_papers_shapes_and_init():
    p = lenet_init(jax.random.key(0))
    assert N_PARAMS == 21840
    assert sum(x.size for x in jax.tree_util.tree_leaves(p)) == 21840
    assert {k: v["w"].shape for k, v in p.items()} == {k: s for k, (s, _) in LAYERS.items()}
    assert [v["b"].shape for v in p.values()] == [(10,), (20,), (50,), (10,)]
    for name, (_, fan_in) in LAYERS.items():
        for leaf in p[name].values():
            assert float(jnp.max(jnp.abs(leaf))) <= 1 / np.sqrt(fan_in)
            assert float(jnp.std(leaf)) > 0.4 / np.sqrt(fan_in)  # uniform, std 0.577/sqrt(f)
    x = data.load_builtin().test_x[:8].astype(np.float32)
    np.testing.assert_allclose(lenet_apply(p, jnp.asarray(x)), reference_lenet(p, x),
                               rtol=1e-4, atol=1e-3)
    flat = MNIST(MNISTProtocol(), data.load_builtin()).init_params(jax.random.key(0), None)
    assert flat.shape == (21840,) and flat.dtype == jnp.float32
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(jnp.array_equal, unravel(flat), p))


def test_dropout_mask_is_inverted_dropout_at_one_half():
    m = np.asarray(dropout_mask(jax.random.key(1), 2000, jnp.float32))
    assert set(np.unique(m)) == {0.0, 2.0}
    assert abs(m.mean() - 1.0) < 0.02


# --- learners and counting -------------------------------------------------------------


@pytest.fixture(scope="module")
def mnist():
    return MNIST(MNISTProtocol(pixels="standardized"), data.load_builtin())


def test_vmapped_ars_scoring_equals_a_plain_loop(mnist):
    proto = dataclasses.replace(mnist.protocol, ars_action="argmax")
    prob = MNIST(proto, mnist.data)
    inst = prob.bind(prob.shared_data(), ())
    theta = prob.init_params(jax.random.key(0), inst)
    est = ARS(ARSParams(num_directions=6, num_top_directions=3, perturbation=0.03),
              BanditPolicy(prob), top=True, use_filter=True)
    state = est.init(theta)
    state = state._replace(filter=state.filter.push(prob.draw(inst, jax.random.key(9), 40)[0]))
    key = jax.random.key(4)
    k_dir, k_query = jax.random.split(key)

    @jax.jit
    def probe(k_dir, k_query):
        deltas, cands = est.propose(theta, k_dir)
        act, ps = est.policy.bind(est.pstate(state), state.t)
        fb = prob.parameter_oracle(inst).returns(act, cands, ps, k_query)
        return fb.returns[:6], fb.returns[6:], deltas, fb

    r_plus, r_minus, deltas, fb = probe(k_dir, k_query)
    assert fb.samples == 12
    # the loop: the oracle's own draws, one network on one image at a time
    k_ctx, _ = jax.random.split(k_query)
    x, y = prob.draw(inst, k_ctx, 6)
    mean, std = state.filter.mean, state.filter.std()
    apply = jax.jit(prob.apply)
    for k in range(6):
        for sign, got in ((1.0, r_plus), (-1.0, r_minus)):
            logits = apply(theta + sign * 0.03 * deltas[k], (x[k:k + 1] - mean) / std)
            want = 1.0 if int(jnp.argmax(logits)) == int(y[k]) else -1.0
            assert float(got[k]) == want


def test_sample_counts_per_update():
    for protocol, reinforce_batch in (("faithful", 256), ("corrected", 512)):
        cfg = mnist_config(None, 1, 1000, protocol)
        prob = MNIST(cfg.protocol, data.load_builtin())
        counts = {}
        for m in cfg.methods:
            est, _ = get_method(m).build(prob, cfg.methods[m], cfg.protocol)
            counts[m] = samples_per_update(prob, est, (), jnp.zeros(N_PARAMS, jnp.float32))
        assert counts == {"sgd": 64, "reinforce": reinforce_batch, "ars_v2t": 100}


def test_categorical_reinforce_is_the_gradient_of_the_papers_surrogate(mnist):
    inst = mnist.bind(mnist.shared_data(), ())
    theta = mnist.init_params(jax.random.key(2), inst)
    est = CategoricalReinforce(ReinforceParams(batch_size=16), "none")
    key = jax.random.key(3)
    oracle = mnist.action_oracle(inst)
    g, _, n = est.estimate(key, theta, (), oracle)
    assert n == 16
    # replay the oracle's draws and the policy's keys, then differentiate the surrogate
    k_ctx, k_act = jax.random.split(key)
    x, y = mnist.draw(inst, k_ctx, 16)
    k_model, k_a = jax.random.split(k_act)
    logp = jax.nn.log_softmax(mnist.train_apply(theta, x, k_model))
    a = jax.random.categorical(k_a, logp, axis=-1)
    r = mnist.reward(a, y)

    def surrogate(p):  # (1/B) sum_i -r_i log pi(a_i | x_i), PROTOCOL 1.4
        lp = jax.nn.log_softmax(mnist.train_apply(p, x, k_model))
        return -jnp.mean(r * lp[jnp.arange(16), a])

    np.testing.assert_allclose(g, jax.grad(surrogate)(theta), rtol=1e-4, atol=1e-6)
    assert float(jnp.linalg.norm(g)) > 0
    # Q31: a saturated float32 softmax (raw pixels, weights x 30) is exactly 1.0 at the
    # sampled label, so the log-softmax gives no gradient, as the code's clamp does
    hot = theta * 30.0
    probs = jax.nn.softmax(mnist.train_apply(hot, x, k_model))
    assert probs.dtype == jnp.float32 and float(jnp.mean(probs.max(axis=1) == 1.0)) > 0.5
    g_hot, _, _ = est.estimate(key, hot, (), oracle)
    assert float(jnp.linalg.norm(g_hot)) < 1e-3 * float(jnp.linalg.norm(g))


def test_bootstrap_accuracy_equals_scoring_the_drawn_images(mnist):
    proto = dataclasses.replace(mnist.protocol, test_set="bootstrap", test_draws=300)
    prob = MNIST(proto, mnist.data)
    inst = prob.bind(prob.shared_data(), ())
    theta = prob.init_params(jax.random.key(5), inst)
    key = jax.random.key(6)
    acc = float(prob.evaluate(inst, key, theta, None, 0))
    idx = jax.random.randint(key, (300,), 0, 1000)
    x = prob.pixels(jnp.asarray(prob.data.test_x)[idx])
    y = jnp.asarray(prob.data.test_y)[idx]
    want = float(jnp.mean(jnp.argmax(prob.apply(theta, x), -1) == y))
    assert acc == pytest.approx(want, abs=1e-6)
    full = float(mnist.evaluate(inst, key, theta, None, 0))
    x = prob.pixels(jnp.asarray(prob.data.test_x))
    want = float(jnp.mean(jnp.argmax(prob.apply(theta, x), -1) == jnp.asarray(prob.data.test_y)))
    assert full == pytest.approx(want, abs=1e-6)


def test_bootstrap_scores_each_distinct_drawn_image_once(mnist, monkeypatch):
    """300 draws from 1,000 images: about 259 distinct, so 400 images are scored, not
    1,000; the accuracy is the same number as scoring every draw, and so is the whole
    test set's pass that stands in when a draw holds more distinct images than that."""
    proto = dataclasses.replace(mnist.protocol, test_set="bootstrap", test_draws=300)
    prob = MNIST(proto, mnist.data)
    assert prob.bootstrap_cap() == 400
    assert MNIST(dataclasses.replace(proto, test_draws=10_000), mnist.data).bootstrap_cap() \
        is None  # every one of the 1,000 is drawn: the whole pass
    inst = prob.bind(prob.shared_data(), ())
    theta = prob.init_params(jax.random.key(5), inst)
    keys = [jax.random.key(s) for s in range(3)]
    want = [float(jnp.mean(prob.correct(inst, theta, None)[
        jax.random.randint(k, (300,), 0, 1000)])) for k in keys]
    assert [float(prob.evaluate(inst, k, theta, None, 0)) for k in keys] == want
    monkeypatch.setattr(MNIST, "bootstrap_cap", lambda self: 100)  # fewer than drawn
    assert [float(prob.evaluate(inst, k, theta, None, 0)) for k in keys] == want


def test_unsupported_methods_and_bad_fields_are_rejected_first():
    with pytest.raises(ConfigError, match="not available for mnist"):
        mnist_config(["newton"], 1, 1000)
    with pytest.raises(ConfigError, match="protocol.ars_dropout"):
        mnist_config(None, 1, 1000, sets=["protocol.ars_dropout=sometimes"])
    with pytest.raises(ConfigError, match="mnist_dir"):
        mnist_config(None, 1, 1000, mnist_dir="/nonexistent/dir")


# --- end to end ------------------------------------------------------------------------


def test_short_run_end_to_end_is_deterministic(tmp_path):
    args = ["run", "mnist", "--seeds", "2", "--budget", "2000", "--grid-points", "2",
            "--protocol", "faithful", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    curves = pd.read_csv(tmp_path / "a" / "curves.csv")
    assert set(curves.metric) == {"accuracy"}
    assert set(curves.method) == {"sgd", "reinforce", "ars_v2t"}
    assert curves.groupby(["method", "seed"]).size().eq(3).all()
    assert curves.value.between(0, 1).all()
    assert (tmp_path / "a" / "mnist.png").stat().st_size > 1000
    assert len(list((tmp_path / "a" / "runs" / "mnist").rglob("*.json"))) == 6
    # SGD learns within 2,000 samples; the others are near chance
    sgd = curves[(curves.method == "sgd") & (curves.samples == 2000)].value
    assert sgd.mean() > 0.2
    # the same seeds give the same numbers (a fresh store, so everything is recomputed)
    cfg = mnist_config(["sgd", "ars_v2t"], 2, 2000, "faithful", grid_points=2)
    again = run_config(cfg, tmp_path / "b")
    key = ["method", "seed", "samples"]
    left = curves[curves.method.isin(["sgd", "ars_v2t"])].sort_values(key).value.to_numpy()
    np.testing.assert_array_equal(left, again.sort_values(key).value.to_numpy())


def test_run_on_idx_files_keeps_its_own_run_ids(tmp_path):
    small_mnist(tmp_path / "idx", n_train=40, n_test=30)
    out = tmp_path / "o"
    args = ["run", "mnist", "--mnist-dir", str(tmp_path / "idx"), "--methods", "sgd",
            "--seeds", "2", "--budget", "640", "--grid-points", "2", "--quiet", "--out",
            str(out)]
    assert main(args) == 0
    runs = list((out / "runs").iterdir())
    assert len(runs) == 1 and runs[0].name.startswith("mnist-idx-")
    curves = pd.read_csv(out / "curves.csv")
    assert curves.value.between(0, 1).all() and len(curves) == 2 * 3
    assert main(["run", "linreg", "--mnist-dir", str(tmp_path), "--quiet"]) == 2


def test_reproduce_on_full_data_checks_it_first_and_says_which(tmp_path, capsys):
    """`reproduce --mnist-dir`: a bad folder or seed count is refused before any work;
    the MNIST section, claim and published check name the data the runs used."""
    import pandas as pd

    from actionspace.cli import main
    from actionspace.report.claims import mnist_claims
    from actionspace.report.published import published_rows
    from actionspace.report.render import _mnist_md

    assert main(["reproduce", "--out", str(tmp_path / "o"), "--mnist-dir",
                 str(tmp_path / "none")]) == 2
    assert "mnist" in capsys.readouterr().err.lower()
    assert main(["reproduce", "--out", str(tmp_path / "o"), "--mnist-seeds", "0"]) == 2
    assert "--mnist-seeds = 0" in capsys.readouterr().err
    assert not (tmp_path / "o" / "linreg").exists()
    small_mnist(tmp_path / "idx")
    df = pd.DataFrame([{"experiment": "mnist", "protocol": "faithful", "method": m,
                        "seed": s, "samples": x, "value": v}
                       for m, v in (("sgd", 0.9), ("reinforce", 0.8), ("ars_v2t", 0.3))
                       for s in (0, 1) for x, v in ((0, 0.1), (5000, v))])
    text = _mnist_md(df, [], ["faithful"], tmp_path / "idx")
    assert f"IDX files in {tmp_path / 'idx'}, idx-" in text and "30 train / 20 test" in text
    assert "built-in data have" not in text
    assert "built-in 5,000-image subset" in _mnist_md(df, [], ["faithful"], None)
    pub = {"samples": [5000], "sgd": [0.5]}
    (far,) = published_rows(df, pub, "mnist", None, builtin=False)
    assert far["near"] == "no: unexplained"
    (gap,) = published_rows(df, pub, "mnist", None, builtin=True)
    assert gap["near"].startswith("no: the built-in data")
    assert mnist_claims(df, "faithful", builtin=False)[0]["verdict"] == "holds"
