"""Per-id hidden-state bookkeeping of the streaming predictor."""
import torch

from scl_framework.features.extractor import extract
from scl_framework.core.frame import Frame
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.drivers.serving import StreamingPredictor


def model():
    torch.manual_seed(0)
    m = LSTMGrid(None, ego=4, grid=8, social=8, joint=16, head=16, neighbours=1)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return m.eval()


def frame(t, ids, positions, velocities):
    return Frame(t, ids, positions, velocities)


def reference(m, frames_of_one_set):
    """Step the model by hand with one state for a fixed set of ids (same order every frame)."""
    state, out = None, []
    for f in frames_of_one_set:
        pred, state = m.step(extract(f, m.feature_extractors()), state)
        out.append(pred)
    return out


def test_states_follow_ids_across_permutations_new_and_dropped_tracks():
    m = model()
    stream = StreamingPredictor(m)
    a = [frame(0.0, [7, 9], [[0, 0], [3, 0]], [[1, 0], [-1, 0.2]]),
         frame(0.2, [7, 9], [[0.2, 0], [2.8, 0.04]], [[1, 0], [-1, 0.2]]),
         frame(0.4, [7, 9], [[0.4, 0], [2.6, 0.08]], [[1, 0.1], [-1, 0.2]])]
    expected = reference(m, a)
    assert torch.allclose(stream(a[0]), expected[0], atol=1e-6)
    # the same pedestrians listed in the other order: each keeps its own state
    swapped = Frame(a[1].time, a[1].ids[::-1], a[1].positions[::-1], a[1].velocities[::-1])
    assert torch.allclose(stream(swapped), expected[1].flip(0), atol=1e-6)
    assert torch.allclose(stream(a[2]), expected[2], atol=1e-6)

    # 9 leaves, 5 arrives: 7 continues its state, 5 starts from zero
    b = frame(0.6, [5, 7], [[2.4, 0.1], [0.6, 0.02]], [[-1, 0.2], [1, 0.1]])
    pred = stream(b)
    assert sorted(stream.tracked_ids.tolist()) == [5, 7]
    obs = extract(b, m.feature_extractors())
    fresh, _ = m.step(obs, None)
    assert torch.allclose(pred[0], fresh[0], atol=1e-6)  # new id: zero state
    assert not torch.allclose(pred[1], fresh[1], atol=1e-4)  # 7 remembers its past

    # 9 comes back: it starts afresh (its old state was dropped)
    c = frame(0.8, [9], [[2.0, 0.2]], [[-1, 0.2]])
    assert torch.allclose(stream(c), m.step(extract(c, m.feature_extractors()), None)[0], atol=1e-6)
    assert stream.tracked_ids.tolist() == [9]


def test_stateless_predictor_streams_too():
    stream = StreamingPredictor(ConstantVelocity())
    pred = stream(frame(0.0, [1, 2], [[0, 0], [1, 1]], [[1, 0], [0, 2]]))
    assert pred.shape == (2, 15, 2) and torch.allclose(pred[1, -1], torch.tensor([0.0, 2.0]))
    assert stream(Frame.empty(0.2)).shape == (0, 15, 2)


def test_velocity_lstm_carries_its_state_from_frame_to_frame():
    from scl_framework.core import schema
    from scl_framework.predictors.lstm import VelocityLSTM
    from tensordict import TensorDict

    torch.manual_seed(0)
    m = VelocityLSTM(hidden=8).eval()
    velocities = [[[1.0, 0.0]], [[1.0, 0.3]], [[0.6, 0.5]]]
    stream = StreamingPredictor(m)
    for i, vel in enumerate(velocities):
        pred = stream(frame(0.2 * i, [4], [[0.2 * i, 0.0]], vel))
    window = TensorDict({schema.OBS_VEL: torch.tensor(velocities).transpose(0, 1)}, batch_size=[1])
    with torch.no_grad():
        expected = m(window).get(schema.PRED_VEL)[:, -1]  # the whole past through the LSTM
    torch.testing.assert_close(pred, expected, rtol=1e-5, atol=1e-6)


def test_hindsight_scores_a_prediction_once_its_horizon_has_been_seen():
    import numpy as np

    from scl_framework.core.frame import DT
    from scl_framework.drivers.serving import Hindsight, future_positions

    scorer, horizon = Hindsight(3), 3
    for k in range(6):
        now, here = k * DT, np.array([[k * DT, 0.0]])  # walks at 1 m/s along x
        scores = scorer.score(now, {7: here[0]})
        assert (scores is None) == (k < horizon)
        if scores is not None:  # exact for the walked velocity, off by 1 m/s * mean(dt, 2 dt, 3 dt) for standing
            assert np.allclose(scores["walk"], [0.0]) and np.allclose(scores["stand"], [2 * DT])
        scorer.add(now, {7: here[0]}, {"walk": {7: future_positions(here, np.ones((1, horizon, 2)) * [1, 0])[0]},
                                       "stand": {7: future_positions(here, np.zeros((1, horizon, 2)))[0]}})
