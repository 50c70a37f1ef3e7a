"""The three-stream LSTM: shapes, CV start, the vmappable twin, streaming steps, overfitting, checkpoints."""
import pytest
import torch
from tensordict import TensorDict

from scl_framework.core.errors import UserError
from scl_framework.learning.metrics import prediction_loss
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.predictors.lstm_grid import DEFAULT_CHECKPOINT, LSTMGrid

SMALL = dict(ego=4, grid=8, social=8, joint=16, head=16, neighbours=2)


def batch(B=3, T=5, neighbours=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        ("obs", "vel"): torch.randn(B, T, 2, generator=g),
        ("obs", "grid"): torch.randn(B, T, 64, generator=g),
        ("obs", "social"): torch.randn(B, T, neighbours, 4, generator=g),
        ("target", "vel"): torch.randn(B, T, 15, 2, generator=g),
    }, batch_size=[B])


def perturbed(model):
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


def test_output_shape_and_fresh_model_is_about_constant_velocity():
    torch.manual_seed(0)
    model = LSTMGrid(None, **SMALL)
    td = batch()
    pred = model(td.clone()).get(("pred", "vel"))
    assert pred.shape == (3, 5, 15, 2)
    offset = (pred - ConstantVelocity()(td.clone()).get(("pred", "vel"))).abs().max()
    assert 0 < offset < 0.01  # m/s: a small live last layer, not a zero one (docs/pretraining.md)
    assert model.trainable and all(not p.requires_grad for p in model.encoder.parameters())
    assert not any(name.startswith("encoder") for name in model.state_dict())


def test_default_sizes_are_the_authors():
    model = LSTMGrid(None)
    assert 2.3e6 < sum(p.numel() for p in model.parameters()) < 2.6e6


@pytest.mark.parametrize("frame", ["ego", "world"])
def test_vmappable_twin_equals_model_and_gives_per_example_gradients(frame, one_thread):
    torch.manual_seed(1)
    model = perturbed(LSTMGrid(None, frame=frame, **SMALL))
    twin = model.vmappable()
    assert list(twin.state_dict()) == list(model.state_dict())
    assert all(a is b for a, b in zip(twin.parameters(), model.parameters()))
    td = batch()
    assert torch.allclose(twin(td.clone()).get(("pred", "vel")), model(td.clone()).get(("pred", "vel")), atol=1e-5)

    params = {k: v.detach() for k, v in model.named_parameters()}

    def loss(p, example):
        return prediction_loss(lambda x: torch.func.functional_call(twin, p, (x,)), example.unsqueeze(0))[0]

    per_example = torch.func.vmap(torch.func.grad(loss), in_dims=(None, 0))(params, td)
    for i in range(len(td)):
        model.zero_grad()
        prediction_loss(model, td[i:i + 1]).sum().backward()
        for name, p in model.named_parameters():
            assert torch.allclose(per_example[name][i], p.grad, atol=1e-5), name


@pytest.mark.parametrize("social", [{}, {"social_extras": True, "social_scale": 0.25}])
def test_streaming_steps_equal_the_window_forward(social):
    torch.manual_seed(2)
    model = perturbed(LSTMGrid(None, **SMALL, **social)).eval()
    td = batch(B=2, T=6)
    window = model(td.clone()).get(("pred", "vel"))
    state = None
    for t in range(6):
        pred, state = model.step(td[:, t].exclude("target"), state)
        assert torch.allclose(pred, window[:, t], atol=1e-5)



def test_inference_steps_on_lstm_cells_equal_the_lstm_layers():
    """Without autograd a step runs torch.lstm_cell (faster); with it, nn.LSTM: the same cell."""
    torch.manual_seed(3)
    model = perturbed(LSTMGrid(None, **SMALL)).eval()
    td = batch(B=4, T=5)
    layer_state = cell_state = None
    for t in range(5):
        obs = td[:, t].exclude("target")
        layer_pred, layer_state = model.step(obs, layer_state)
        with torch.no_grad():
            cell_pred, cell_state = model.step(obs, cell_state)
        assert torch.allclose(cell_pred, layer_pred, atol=1e-6)
        assert all(torch.allclose(cell_state.get(k), layer_state.get(k), atol=1e-6) for k in layer_state.keys())


def test_overfits_a_handful_of_examples(losses_after_training, one_thread):
    torch.manual_seed(3)
    first, last = losses_after_training(LSTMGrid(None, **SMALL), batch(B=4, T=4, seed=5))
    assert last < 0.2 * first


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    torch.manual_seed(4)
    model = perturbed(LSTMGrid(None, **SMALL))
    path = model.save(tmp_path / "m.pt", seed=4)
    loaded = LSTMGrid(path)
    assert loaded.options == model.options
    td = batch()
    assert torch.allclose(loaded(td.clone()).get(("pred", "vel")), model(td.clone()).get(("pred", "vel")))
    assert all(torch.equal(a, b) for a, b in zip(loaded.encoder.state_dict().values(),
                                                  model.encoder.state_dict().values()))
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="bad.pt"):
        LSTMGrid(tmp_path / "bad.pt")
    with pytest.raises(UserError, match="not found"):
        LSTMGrid(tmp_path / "missing.pt")
    with pytest.raises(UserError, match="unknown lstm_grid option"):
        LSTMGrid(None, colour="red")


def test_shipped_checkpoint_loads_safely_with_its_provenance():
    data = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    assert data["meta"]["seed"] == 0 and data["meta"]["epochs"] == 6 and data["meta"]["stride"] == 5
    model = LSTMGrid()  # "default"
    assert model.options["frame"] == "ego" and 2.3e6 < sum(p.numel() for p in model.parameters()) < 2.6e6
