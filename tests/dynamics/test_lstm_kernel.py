"""The fused LSTM kernel computes what ``nn.LSTM`` computes: values and gradients."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from cadelac.dynamics import ContextualDeLaN, ModelConfig
from cadelac.dynamics import encoder as encoder_module
from cadelac.dynamics.lstm_kernel import lstm_last_output

# (inputs, hidden, layers, steps): the paper's encoder, and shapes that take the kernel's
# other code paths (4 gate rows per block when 4 * hidden is not a multiple of 8, one layer,
# column counts that leave remainders in the register blocks).
SHAPES = [(21, 10, 5, 15), (5, 3, 2, 4), (3, 7, 1, 6)]


def _lstm(inputs: int, hidden: int, layers: int, dtype: torch.dtype, seed: int = 0) -> nn.LSTM:
    torch.manual_seed(seed)
    lstm = nn.LSTM(inputs, hidden, num_layers=layers, batch_first=True).to(dtype)
    with torch.no_grad():  # larger than the default init: saturating gates are exercised too
        for p in lstm.parameters():
            p.mul_(3.0)
    return lstm


def _values_and_grads(
    lstm: nn.LSTM, x: torch.Tensor, weights: torch.Tensor, fused: bool
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    out = lstm_last_output(lstm, x) if fused else lstm(x)[0][:, -1]
    assert out is not None
    grads = torch.autograd.grad((out * weights).sum(), [x, *lstm.parameters()])
    return out.detach(), list(grads)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("batch", [1, 19, 70])
def test_float64_matches_nn_lstm_in_values_and_all_gradients(
    shape: tuple[int, int, int, int], batch: int
) -> None:
    inputs, hidden, layers, steps = shape
    lstm = _lstm(inputs, hidden, layers, torch.float64)
    g = torch.Generator().manual_seed(batch)
    x = torch.randn(batch, steps, inputs, dtype=torch.float64, generator=g).requires_grad_()
    w = torch.randn(batch, hidden, dtype=torch.float64, generator=g)
    ref, ref_grads = _values_and_grads(lstm, x, w, fused=False)
    out, grads = _values_and_grads(lstm, x, w, fused=True)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-13)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-12)


def test_gradcheck_against_finite_differences() -> None:
    lstm = _lstm(3, 2, 2, torch.float64, seed=3)
    x = torch.randn(5, 4, 3, dtype=torch.float64, requires_grad=True)

    def f(x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
        out = lstm_last_output(lstm, x)
        assert out is not None
        return out

    assert torch.autograd.gradcheck(f, (x, *lstm.parameters()), eps=1e-6, atol=1e-7)


def test_float32_is_close_to_nn_lstm() -> None:
    lstm = _lstm(21, 10, 5, torch.float32)
    x = torch.randn(300, 15, 21, requires_grad=True)
    w = torch.randn(300, 10)
    ref, ref_grads = _values_and_grads(lstm, x, w, fused=False)
    out, grads = _values_and_grads(lstm, x, w, fused=True)
    torch.testing.assert_close(out, ref, rtol=0, atol=2e-6)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=2e-4 * float(b.abs().max()))


def test_threads_change_only_the_summation_order() -> None:
    lstm = _lstm(21, 10, 5, torch.float64)
    x = torch.randn(200, 15, 21, dtype=torch.float64)
    w = torch.randn(200, 10, dtype=torch.float64)
    before = torch.get_num_threads()
    try:
        results = []
        for threads in (1, 2, 1):
            torch.set_num_threads(threads)
            results.append(_values_and_grads(lstm, x.clone().requires_grad_(), w, fused=True))
    finally:
        torch.set_num_threads(before)
    (o1, g1), (o2, g2), (o1b, g1b) = results
    assert torch.equal(o1, o2)  # the forward pass is per sequence: bit-identical
    assert torch.equal(o1, o1b) and all(torch.equal(a, b) for a, b in zip(g1, g1b, strict=True))
    for a, b in zip(g1, g2, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-13)


def test_two_graphs_alive_at_once_keep_their_own_state() -> None:
    """Forward state buffers are pooled: a second forward before the first backward must
    not overwrite the first one's."""
    lstm = _lstm(4, 3, 2, torch.float64)
    x1 = torch.randn(40, 5, 4, dtype=torch.float64, requires_grad=True)
    x2 = torch.randn(40, 5, 4, dtype=torch.float64, requires_grad=True)
    out1, out2 = lstm_last_output(lstm, x1), lstm_last_output(lstm, x2)
    assert out1 is not None and out2 is not None
    (g1,) = torch.autograd.grad(out1.sum(), [x1])
    (g2,) = torch.autograd.grad(out2.sum(), [x2])
    (r1,) = torch.autograd.grad(lstm(x1)[0][:, -1].sum(), [x1])
    (r2,) = torch.autograd.grad(lstm(x2)[0][:, -1].sum(), [x2])
    torch.testing.assert_close(g1, r1, rtol=1e-11, atol=1e-12)
    torch.testing.assert_close(g2, r2, rtol=1e-11, atol=1e-12)


def test_a_retained_graph_backpropagates_twice_alike() -> None:
    lstm = _lstm(4, 3, 2, torch.float64)
    x = torch.randn(8, 5, 4, dtype=torch.float64, requires_grad=True)
    out = lstm_last_output(lstm, x)
    assert out is not None
    (g1,) = torch.autograd.grad(out.sum(), [x], retain_graph=True)
    lstm_last_output(lstm, torch.randn(8, 5, 4, dtype=torch.float64))  # reuses a buffer
    (g2,) = torch.autograd.grad(out.sum(), [x])
    assert torch.equal(g1, g2)


def test_nan_in_the_input_propagates_to_the_output() -> None:
    """The NaN stop of training relies on a NaN loss, so the kernel must not hide one."""
    lstm = _lstm(4, 3, 2, torch.float32)
    x = torch.randn(20, 5, 4)
    x[3, 2, 1] = float("nan")
    with torch.no_grad():
        out = lstm_last_output(lstm, x)
    assert out is not None
    assert torch.isnan(out[3]).all()
    assert torch.isfinite(torch.cat((out[:3], out[4:]))).all()


def test_unsupported_modules_and_dtypes_fall_back() -> None:
    assert lstm_last_output(_lstm(4, 3, 1, torch.float32), torch.randn(2, 3, 4).half()) is None
    proj = nn.LSTM(4, 3, batch_first=True, proj_size=2)
    assert lstm_last_output(proj, torch.randn(2, 3, 4)) is None
    time_major = nn.LSTM(4, 3)
    assert lstm_last_output(time_major, torch.randn(2, 3, 4)) is None


def test_encoder_uses_the_kernel_for_training_batches_and_matches_nn_lstm(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The kernel path folds the input normalisation into the first layer: same z and the
    same gradients for every encoder parameter as normalising first and running nn.LSTM."""
    torch.manual_seed(0)
    model = ContextualDeLaN(ModelConfig()).double()
    enc = model.encoder
    enc.set_normalization(torch.randn(21, dtype=torch.float64), torch.rand(21) * 3 + 0.1)
    history = torch.randn(encoder_module.FUSED_MIN_BATCH, 15, 21, dtype=torch.float64) * 2
    calls: list[int] = []
    real = encoder_module.lstm_last_output

    def spy(lstm: nn.LSTM, x: torch.Tensor, *norm: torch.Tensor) -> torch.Tensor | None:
        calls.append(x.shape[0])
        return real(lstm, x, *norm)

    monkeypatch.setattr(encoder_module, "lstm_last_output", spy)
    z = model.encode(history)
    assert calls == [encoder_module.FUSED_MIN_BATCH]
    model.encode(history[:1])  # online-sized batches stay on nn.LSTM
    assert calls == [encoder_module.FUSED_MIN_BATCH]
    ref = enc.head(enc.lstm((history - enc.input_mean) / enc.input_std)[0][:, -1])
    torch.testing.assert_close(z, ref, rtol=0, atol=1e-13)
    weights = torch.randn_like(z)
    params = list(enc.parameters())
    got = torch.autograd.grad((z * weights).sum(), params)
    want = torch.autograd.grad((ref * weights).sum(), params)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-12)


def test_statistics_of_the_wrong_size_are_refused() -> None:
    lstm = _lstm(4, 3, 1, torch.float32)
    with pytest.raises(ValueError, match="3 statistics for 4 input features"):
        lstm_last_output(lstm, torch.randn(2, 3, 4), torch.zeros(3), torch.ones(3))


def test_a_non_cpu_device_takes_nn_lstm(monkeypatch: pytest.MonkeyPatch) -> None:
    """Training on CUDA runs unchanged: off the CPU the kernel is never built or called and
    the encoder's own nn.LSTM runs. Checked on torch's ``meta`` device (shapes only), which
    stands for any non-CPU device here, with the kernel builder made to fail if reached."""
    import cadelac.dynamics.lstm_kernel as kernel_module

    def no_kernel(*_: object) -> None:
        raise AssertionError("the fused CPU kernel was reached for a non-CPU tensor")

    monkeypatch.setattr(kernel_module, "kernel_for", no_kernel)
    model = ContextualDeLaN(ModelConfig()).to("meta")
    history = torch.empty(2 * encoder_module.FUSED_MIN_BATCH, 15, 21, device="meta")
    assert lstm_last_output(model.encoder.lstm, history) is None
    z = model.encode(history)
    assert z.device.type == "meta" and z.shape == (2 * encoder_module.FUSED_MIN_BATCH, 10)
