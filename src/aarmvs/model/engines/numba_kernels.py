"""Compiled CPU loops (numba) for the fused engine's element-wise work between two convolutions.

Each kernel is one pass over memory that replaces a run of eager tensor operations (see
:mod:`.compiled`, which holds the eager forms and picks the backend). They read and write the engine's
pixel-major buffers in place through NumPy views of the tensors; bfloat16 buffers are passed as their
``uint16`` bit patterns and converted in the loops (round to nearest even, as torch converts).

Transcendentals: without a vector math library numba calls the scalar ``expf`` (about 3 ns each
here), so ``exp`` is written out (range reduction, a polynomial, the exponent bits), which vectorises
(AVX2/AVX-512); ``sigmoid(x) = 1 / (2 + expm1(-x))``, ``tanh(x) = expm1(2x) / (expm1(2x) + 2)``.

Compiled on first use, only those a run's dtype calls, and cached on disk (numba's ``cache=True``, in
:func:`.kernel_cache.cache_folder`); a run's first compile is split over idle cores (:mod:`.kernel_compile`). The helpers are plain kernels that LLVM inlines, not numba's
``inline="always"`` (which copies their typed IR into every call site): that halved the compile time
(42.7 against 20.3 CPU s for a float32 sweep's kernels) at the same sweep speed. The helpers have no
Python or C entry points (``no_cpython_wrapper``, ``no_cfunc_wrapper``): numba would build and link
them into every kernel that calls them; without them the kernels' machine code is the same and a
dtype's kernels compile in 5-10% less CPU time.
"""

from __future__ import annotations

import os

import numpy as np
from llvmlite import binding, ir

from aarmvs.model.engines.kernel_cache import use_cache_folder


def _prefer_wide_vectors() -> None:
    """LLVM tunes recent Intel CPUs to 256-bit vectors; these loops run faster with 512-bit ones where the
    CPU has them (the cell update: 5.5 against 6.1 ms in float32, 7.9 against 10.9 ms in bfloat16).
    Takes effect when numba is first imported here; ``NUMBA_CPU_FEATURES`` set by the user wins."""
    features = binding.get_host_cpu_features().flatten()
    if "+avx512f" in features and "NUMBA_CPU_FEATURES" not in os.environ:
        os.environ["NUMBA_CPU_FEATURES"] = features + ",-prefer-256-bit"


_prefer_wide_vectors()
use_cache_folder()

from numba import njit, types  # noqa: E402  (after the CPU features are set)
from numba.extending import intrinsic, overload  # noqa: E402

_JIT = dict(fastmath={"contract", "reassoc", "nsz"}, boundscheck=False, error_model="numpy", cache=True, nogil=True)
#: The helpers the kernels call: compiled into each kernel that calls them, not cached on their own (so that
#: processes compiling disjoint kernels at once never write the same cache index: :mod:`.kernel_compile`), and
#: not callable from Python (no wrappers to compile and link).
_INNER = {**_JIT, "cache": False, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}

# exp(x) = 2^n * exp(r) with n = round(x / ln 2) and r = x - n ln 2 in [-ln2/2, ln2/2], ln 2 split in two
# parts (Cody and Waite) so that n ln 2 is exact; exp(r) - 1 from its Taylor series to r^7 / 7!
# (truncation below 6e-9), 2^n from its exponent bits.
_LOG2E = np.float32(1.4426950408889634)
_LN2_HIGH = np.float32(0.693359375)
_LN2_LOW = np.float32(-2.12194440e-4)
_EXP_LOW, _EXP_HIGH = np.float32(-87.0), np.float32(88.0)
_T2, _T3, _T4, _T5, _T6, _T7 = (np.float32(1.0 / f) for f in (2.0, 6.0, 24.0, 120.0, 720.0, 5040.0))
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)
_TWO = np.float32(2.0)
_MIN_SOURCE_DEPTH = np.float32(1e-6)
#: The gather prefetches the corner rows of the pixel this many pixels ahead: the warped rows do not
#: follow a pattern the hardware prefetcher sees (the cost pass took 3.4-4.8 ms per view in the sweep
#: without, 2.8-3.3 ms with, alternating in one run; 32 of 4, 16, 32, 64 pixels ahead).
_PREFETCH_AHEAD = 32
#: float32 elements per 64-byte cache line.
_LINE = 16
#: Pixels summed in float32 before the partial sums are added in float64.
_BLOCK = 4096


@intrinsic
def _float_from_bits(typingctx, bits):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return types.float32(types.uint32), codegen


@intrinsic
def _bits_from_float(typingctx, value):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(32))

    return types.uint32(types.float32), codegen


@intrinsic
def _prefetch(typingctx, array, element):
    """Asks the CPU to fetch the cache line holding flat element ``element`` of a C-contiguous array."""
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        address = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        prefetch = builder.module.declare_intrinsic(
            "llvm.prefetch", fnty=ir.FunctionType(ir.VoidType(), [address.type, i32, i32, i32])
        )
        # read, highest locality, data cache
        builder.call(prefetch, [address, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return types.void(array, element), codegen


@njit(**_INNER)
def _from_bf16(bits):
    return _float_from_bits(np.uint32(bits) << np.uint32(16))


@njit(**_INNER)
def _to_bf16(value):
    bits = _bits_from_float(value)
    return np.uint16((bits + np.uint32(0x7FFF) + ((bits >> np.uint32(16)) & np.uint32(1))) >> np.uint32(16))


# Two-dimensional indexing throughout: flat indices computed by hand kept LLVM from vectorising
# (4.8 ms against 21.7 ms for the cell update at 320x240).
def _load(array, row, column):
    """Element ``[row, column]`` of a float32 array, or of a bfloat16 one given as ``uint16``, as float32."""


def _store(array, row, column, value):
    """Stores float32 ``value`` at ``[row, column]`` of a float32 array, or of a bfloat16 one as ``uint16``."""


@overload(_load)
def _load_typed(array, row, column):
    if array.dtype == types.uint16:
        return lambda array, row, column: _from_bf16(array[row, column])
    return lambda array, row, column: np.float32(array[row, column])


@overload(_store)
def _store_typed(array, row, column, value):
    if array.dtype == types.uint16:
        def store_low(array, row, column, value):
            array[row, column] = _to_bf16(value)

        return store_low

    def store(array, row, column, value):
        array[row, column] = value

    return store


@njit(**_INNER)
def _expm1(x):
    """``exp(x) - 1`` without cancellation near 0: ``2^n (exp(r) - 1) + (2^n - 1)``."""
    x = min(max(x, _EXP_LOW), _EXP_HIGH)
    n = np.floor(x * _LOG2E + _HALF)
    r = (x - n * _LN2_HIGH) - n * _LN2_LOW
    taylor = (((((((_T7 * r + _T6) * r + _T5) * r + _T4) * r + _T3) * r + _T2) * r + _ONE) * r)  # exp(r) - 1
    scale = _float_from_bits(np.uint32(np.int32(n) + 127) << np.uint32(23))
    return scale * taylor + (scale - _ONE)


@njit(**_INNER)
def _sigmoid(x):
    return _ONE / (_TWO + _expm1(-x))


@njit(**_INNER)
def _tanh(x):
    """``expm1(2x) / (expm1(2x) + 2)``: exactly +-1 where float32 ``tanh`` saturates, relative accuracy
    near 0."""
    e = _expm1(_TWO * x)
    return e / (e + _TWO)


# Warp and matching cost ------------------------------------------------------------------------------
@njit(**_JIT)
def bilinear_taps(rays, trans, depth, width, height, view_rows, first_row, weights):
    """First corner row ``first_row (P,)`` int64 and weights ``weights (4, P)`` of the warp at ``depth``.

    ``rays (3, P)``, ``trans (3,)`` of the view pair; ``depth`` of size 1 (a plane) or ``P``; the view's
    slot in the padded table starts at row ``view_rows``. The eager ``gather.bilinear_taps``'s arithmetic:
    ``align_corners=True`` weights, corners outside the image on the zero border, points behind the
    source camera at ``(-1, -1)`` (all four corners zero). One pass over the pixels (it vectorises).
    """
    pixels = rays.shape[1]
    padded_width = width + 2
    far_x, far_y = np.float32(width), np.float32(height)
    per_pixel = depth.shape[0] > 1
    for p in range(pixels):
        d = depth[p] if per_pixel else depth[0]
        x = rays[0, p] * d + trans[0]
        y = rays[1, p] * d + trans[1]
        z = rays[2, p] * d + trans[2]
        in_front = z > _MIN_SOURCE_DEPTH
        safe_z = z if in_front else _ONE
        x = x / safe_z if in_front else np.float32(-1.0)
        y = y / safe_z if in_front else np.float32(-1.0)
        # Clamped so that NaN (an overflow of extreme depths or cameras) lands on the border too: an index
        # from NaN would read outside the table.
        x = min(x, far_x) if x >= np.float32(-1.0) else np.float32(-1.0)
        y = min(y, far_y) if y >= np.float32(-1.0) else np.float32(-1.0)
        corner_x = min(np.floor(x), far_x - _ONE)
        corner_y = min(np.floor(y), far_y - _ONE)
        fx, fy = x - corner_x, y - corner_y
        nx, ny = _ONE - fx, _ONE - fy
        weights[0, p] = ny * nx
        weights[1, p] = ny * fx
        weights[2, p] = fy * nx
        weights[3, p] = fy * fx
        first_row[p] = view_rows + (np.int64(corner_y) + 1) * padded_width + np.int64(corner_x) + 1


@njit(**_INNER)
def _sampled_difference(table, r0, r2, w0, w1, w2, w3, rr, c):
    """The bilinear sample of channel ``c`` from the corner rows ``r0, r0+1, r2, r2+1`` minus the reference row."""
    return w0 * table[r0, c] + w1 * table[r0 + 1, c] + w2 * table[r2, c] + w3 * table[r2 + 1, c] - table[rr, c]


@njit(**_INNER)
def _gathered_cost(table, first_row, weights, padded_width, reference_rows, cost, channels):
    pixels = cost.shape[0]
    for p in range(pixels):
        if p + _PREFETCH_AHEAD < pixels:  # two pairs of adjacent rows: the corners' cache lines
            ahead = first_row[p + _PREFETCH_AHEAD] * channels
            for element in range(0, 2 * channels, _LINE):
                _prefetch(table, ahead + element)
                _prefetch(table, ahead + padded_width * channels + element)
        r0 = first_row[p]
        r2 = r0 + padded_width
        w0, w1, w2, w3 = weights[0, p], weights[1, p], weights[2, p], weights[3, p]
        rr = reference_rows + p
        for c in range(channels):
            value = _sampled_difference(table, r0, r2, w0, w1, w2, w3, rr, c)
            _store(cost, p, c, value * value)


@njit(**_JIT)
def gathered_cost(table, first_row, weights, padded_width, reference_rows, cost):
    """``cost[p] = (sum_k weights[k, p] * table[corner_k(p)] - table[reference_rows + p])^2`` (the four
    bilinear corners from ``first_row``), as ``embedding_bag`` sums them; ``cost (P, C)`` float32, or
    bfloat16 bits (rounded once). The network's 32 channels run a copy compiled for that width."""
    channels = cost.shape[1]
    if channels == 32:
        _gathered_cost(table, first_row, weights, padded_width, reference_rows, cost, 32)
    else:
        _gathered_cost(table, first_row, weights, padded_width, reference_rows, cost, channels)


# Reweighting tail and aggregation over the views -----------------------------------------------------
@njit(**_INNER)
def _group_affine(sums, squares, count, groups, eps, weight, bias):
    """Per-channel float32 ``(scale, shift)`` with ``GroupNorm(x) = x * scale + shift``, from the float64
    per-channel sums and sums of squares of ``count`` values each (variance ``E[x^2] - E[x]^2``)."""
    channels = sums.shape[0]
    per_group = channels // groups
    scale, shift = np.empty(channels, np.float32), np.empty(channels, np.float32)
    for g in range(groups):
        group_sum, group_square = 0.0, 0.0
        for c in range(g * per_group, (g + 1) * per_group):  # a loop, not slices and sum(): half the compile time
            group_sum += sums[c]
            group_square += squares[c]
        mean = group_sum / (per_group * count)
        variance = max(group_square / (per_group * count) - mean * mean, 0.0)
        inverse = 1.0 / np.sqrt(variance + eps)
        for c in range(g * per_group, (g + 1) * per_group):
            scale[c] = inverse * weight[c]
            shift[c] = bias[c] - mean * inverse * weight[c]
    return scale, shift


@njit(**_INNER)
def _planar_affine(planes, groups, eps, weight, bias):
    """:func:`_group_affine` of planar ``(C, P)`` float32 data: float32 sums over blocks of pixels (they
    vectorise) added in float64."""
    channels, pixels = planes.shape
    sums, squares = np.zeros(channels, np.float64), np.zeros(channels, np.float64)
    for c in range(channels):
        for start in range(0, pixels, _BLOCK):
            block_sum, block_square = np.float32(0.0), np.float32(0.0)
            for p in range(start, min(start + _BLOCK, pixels)):
                value = planes[c, p]
                block_sum += value
                block_square += value * value
            sums[c] += block_sum
            squares[c] += block_square
    return _group_affine(sums, squares, pixels, groups, eps, weight, bias)


@njit(**_INNER)
def _normalised_linear4(planes, scale, shift, relu, weight, bias, out):
    """``out = weight @ act(planes * scale + shift) + bias`` for planar ``(4, P)`` data (a GroupNorm's affine
    map, a ReLU if ``relu``, a 1x1 convolution) in one pass along the pixels."""
    zero = np.float32(0.0)
    for p in range(planes.shape[1]):
        a0 = planes[0, p] * scale[0] + shift[0]
        a1 = planes[1, p] * scale[1] + shift[1]
        a2 = planes[2, p] * scale[2] + shift[2]
        a3 = planes[3, p] * scale[3] + shift[3]
        if relu:
            a0, a1, a2, a3 = max(a0, zero), max(a1, zero), max(a2, zero), max(a3, zero)
        for o in range(4):
            out[o, p] = bias[o] + weight[o, 0] * a0 + weight[o, 1] * a1 + weight[o, 2] * a2 + weight[o, 3] * a3


# The reweighting of one view: its 3x3 conv's output made planar, the tail's factor, the weighted sum. Three
# kernels (not one) so that a first run compiles them in parallel shares, and each dtype compiles only the
# conversion it calls; they make the same passes over the planes as one kernel would.
@njit(**_JIT)
def shifted_tap_sums(taps, bias, width, planar):
    """``planar (4, P)``: a 3x3 convolution with 4 outputs (zero padding) from its per-pixel tap products
    ``taps (P, 36)`` float32, column ``(3 dy + dx) * 4 + o`` holding pixel ``p``'s contribution to output ``o``
    of the pixel at offset ``(1 - dy, 1 - dx)``: for each pixel, the bias plus its 3x3 neighbours' products
    (the float32 reweighting conv, a matrix product before this)."""
    pixels = taps.shape[0]
    height = pixels // width
    for y in range(height):
        for x in range(width):
            a0, a1, a2, a3 = bias[0], bias[1], bias[2], bias[3]
            for dy in range(max(0, 1 - y), min(3, height + 1 - y)):  # the taps inside the image
                for dx in range(max(0, 1 - x), min(3, width + 1 - x)):
                    q = (y + dy - 1) * width + x + dx - 1
                    t = (dy * 3 + dx) * 4
                    a0 += _load(taps, q, t)  # not taps[q, t]: that compiled to slower code (5.4 against 5.1 ms)
                    a1 += _load(taps, q, t + 1)
                    a2 += _load(taps, q, t + 2)
                    a3 += _load(taps, q, t + 3)
            p = y * width + x
            planar[0, p], planar[1, p], planar[2, p], planar[3, p] = a0, a1, a2, a3


@njit(**_JIT)
def planar_from_pixels(conv, planar):
    """``planar (K, P)`` float32 = ``conv (P, K)`` transposed (float32, or bfloat16 bits: the bf16 reweighting
    conv's output)."""
    for p in range(conv.shape[0]):
        for k in range(conv.shape[1]):
            planar[k, p] = _load(conv, p, k)


@njit(**_JIT)
def reweight_factor(scratch, norms, norm_eps, norm_groups, linear_weights, linear_biases, last_weight, last_bias):
    """``scratch[1, 0] = 1 + w``, ``w`` the reweighting tail on the planar conv output ``scratch[0] (K, P)``
    (:func:`shifted_tap_sums` or :func:`planar_from_pixels`); ``scratch (4, K, P)`` float32, its last two
    planes the residual block's. ``norms (3, 2, K)`` the three GroupNorms' weights and biases,
    ``linear_weights (2, K, K)``/``linear_biases (2, K)`` the residual block's 1x1 convs, ``last_weight
    (K,)``/``last_bias`` the head."""
    planar, hidden_a, stem, stem_b = scratch[0], scratch[1], scratch[2], scratch[3]
    pixels = planar.shape[1]
    # The tail in four passes along the planes: GroupNorm statistics need every pixel before the next step.
    scale, shift = _planar_affine(planar, norm_groups, norm_eps, norms[0, 0], norms[0, 1])
    _normalised_linear4(planar, scale, shift, True, linear_weights[0], linear_biases[0], stem)
    inner_scale, inner_shift = _planar_affine(stem, norm_groups, norm_eps, norms[1, 0], norms[1, 1])
    _normalised_linear4(stem, inner_scale, inner_shift, True, linear_weights[1], linear_biases[1], stem_b)
    outer_scale, outer_shift = _planar_affine(stem_b, norm_groups, norm_eps, norms[2, 0], norms[2, 1])
    factor = hidden_a[0]
    zero = np.float32(0.0)
    for p in range(pixels):  # head(relu(outer_norm(stem_b) + relu(norm(conv)))), its sigmoid, plus one
        head = last_bias
        for k in range(4):
            block_input = max(planar[k, p] * scale[k] + shift[k], zero)
            head += last_weight[k] * max(stem_b[k, p] * outer_scale[k] + outer_shift[k] + block_input, zero)
        factor[p] = _ONE + _sigmoid(head)


@njit(**_JIT)
def accumulate_weighted(factor, cost, total, first, divisor, target):
    """``total (+)= factor * cost`` (``factor (P,)`` from :func:`reweight_factor`; ``cost (P, C)`` float32 or
    bfloat16 bits); ``first``: the first view (``total`` is overwritten). ``total`` holds the sum in its
    first ``C`` columns (it may be ``target`` itself). For the last view pass ``target`` (else an empty
    array): it receives ``total / divisor`` in its first ``C`` columns instead of ``total``."""
    channels = cost.shape[1]
    write_target = target.shape[0] > 0
    for p in range(cost.shape[0]):
        f = factor[p]
        if write_target and first:  # a single source view
            for c in range(channels):
                _store(target, p, c, f * _load(cost, p, c) / divisor)
        elif write_target:
            for c in range(channels):
                _store(target, p, c, (total[p, c] + f * _load(cost, p, c)) / divisor)
        elif first:
            for c in range(channels):
                total[p, c] = f * _load(cost, p, c)
        else:
            for c in range(channels):
                total[p, c] += f * _load(cost, p, c)


@njit(**_JIT)
def mean_cost_into(total, divisor, buffer):
    """``buffer[:, :C] = total / divisor`` (minus the mean over the views: ``divisor = -(N - 1)``)."""
    pixels, channels = total.shape
    for p in range(pixels):
        for c in range(channels):
            _store(buffer, p, c, total[p, c] / divisor)


# ConvLSTM cell update --------------------------------------------------------------------------------
@njit(**_INNER)
def _lstm_update(gates, cell, buffer, column, mirror, mirror_column, width, pooled, hidden):
    pool = pooled.shape[0] > 0
    for p in range(cell.shape[0]):
        for j in range(hidden):
            i = _sigmoid(_load(gates, p, j))
            f = _sigmoid(_load(gates, p, hidden + j))
            o = _sigmoid(_load(gates, p, 2 * hidden + j))
            g = _tanh(_HALF * _load(gates, p, 3 * hidden + j))
            c = f * cell[p, j] + i * g
            cell[p, j] = c
            _store(buffer, p, column + j, o * _tanh(c))
        if mirror.shape[0] > 0:
            for j in range(hidden):
                mirror[p, mirror_column + j] = buffer[p, column + j]
        if pool and (p + 1) % (2 * width) == 0:  # the second row of a pair is complete
            _pool_row_pair(buffer, column, hidden, p + 1 - 2 * width, width, pooled)


@njit(**_JIT)
def lstm_update(gates, cell, buffer, column, mirror, mirror_column, width, pooled):
    """One ConvLSTM state update from the gate convolution ``gates (P, 4h)`` (order i, f, o, g).

    ``c' = sig(f) c + sig(i) tanh(g)``, ``h' = sig(o) tanh(c')``; ``cell (P, h)`` float32 in place; ``h'``
    into ``buffer[:, column:column+h]`` and, unless ``mirror`` is empty, ``mirror[:, mirror_column:...]``.
    The candidate gate's kernel rows are doubled by the engine (its eager form uses
    ``tanh z = 2 sig(2z) - 1``), so ``g`` here is ``tanh(gates / 2)``. Unless ``pooled`` is empty, the
    2x2 max-pool of ``h'`` (an image ``width`` pixels wide) goes into its first ``h`` columns, each pair
    of rows as soon as it is done (while it is in cache). Cells with ``h = 16`` (all but the last of the
    network) run a copy compiled for that width (bfloat16: 9.4-9.7 against 11.2-11.6 ms at 320x240;
    for ``h = 8`` the fixed width was slower).
    """
    hidden = cell.shape[1]
    if hidden == 16:
        _lstm_update(gates, cell, buffer, column, mirror, mirror_column, width, pooled, 16)
    else:
        _lstm_update(gates, cell, buffer, column, mirror, mirror_column, width, pooled, hidden)


@njit(**_INNER)
def _pool_row_pair(source, column, channels, top_start, width, target):
    """2x2 max-pool of the two image rows starting at pixel ``top_start`` into one row of ``target``."""
    half_width = width // 2
    out_start = top_start // 4
    for x in range(half_width):
        top = top_start + 2 * x
        bottom = top + width
        for c in range(channels):
            a = max(_load(source, top, column + c), _load(source, top + 1, column + c))
            b = max(_load(source, bottom, column + c), _load(source, bottom + 1, column + c))
            _store(target, out_start + x, c, max(a, b))


# The upsampling's GroupNorm and the score convolution -------------------------------------------------
@njit(**_JIT)
def group_norm_relu_into(values, groups, weight, bias, eps, target):
    """``target[:, :C] = relu(GroupNorm(values))`` for a pixel-major ``values (P, C)`` (channel ``c`` in group
    ``c // (C / groups)``): one pass for the group means and mean squares (float32 sums over blocks of
    pixels added in float64; variance ``E[x^2] - E[x]^2``), one for the affine map and the ReLU."""
    pixels, channels = values.shape
    sums, squares = np.zeros(channels, np.float64), np.zeros(channels, np.float64)
    block_sums, block_squares = np.empty(channels, np.float32), np.empty(channels, np.float32)
    for start in range(0, pixels, _BLOCK):
        block_sums[:] = 0.0
        block_squares[:] = 0.0
        for p in range(start, min(start + _BLOCK, pixels)):
            for c in range(channels):
                value = _load(values, p, c)
                block_sums[c] += value
                block_squares[c] += value * value
        for c in range(channels):
            sums[c] += block_sums[c]
            squares[c] += block_squares[c]
    scale, shift = _group_affine(sums, squares, pixels, groups, eps, weight, bias)
    for p in range(pixels):
        for c in range(channels):
            _store(target, p, c, max(_load(values, p, c) * scale[c] + shift[c], np.float32(0.0)))


@njit(**_JIT)
def as_float32_into(values, out):
    """``out (P, C)`` float32 = ``values (P, C)`` (float32, or bfloat16 bits; a column slice may be strided)."""
    for p in range(values.shape[0]):
        for c in range(values.shape[1]):
            out[p, c] = _load(values, p, c)


@njit(**_JIT)
def score_from_taps(taps, bias, width, score):
    """``score (P,)``: a 3x3 convolution with one output (zero padding) from its planar tap products
    ``taps (9, P)`` (row ``3 dy + dx``: each pixel's contribution to the pixel at offset ``(1 - dy,
    1 - dx)``): the bias plus nine shifted planes, added along image rows (they vectorise)."""
    pixels = taps.shape[1]
    height = pixels // width
    for p in range(pixels):
        score[p] = bias
    for y in range(height):
        row = y * width
        for dy in range(max(0, 1 - y), min(3, height + 1 - y)):  # the taps inside the image
            source = (y + dy - 1) * width
            for dx in range(3):
                tap = taps[dy * 3 + dx]
                for x in range(max(0, 1 - dx), min(width, width + 1 - dx)):
                    score[row + x] += tap[source + x + dx - 1]


# The online softmax over the hypotheses ---------------------------------------------------------------
@njit(**_INNER)
def _exp(x):
    return _expm1(x) + _ONE


@njit(**_JIT)
def softmax_argmax_update(score, count, running_max, running_sum, index, previous, left, right, right_pending):
    """Adds hypothesis ``count``'s ``score (P,)`` to the running maximum, the running sum of
    ``exp(score - max)`` and the winner's index, in place (:class:`aarmvs.model.streaming.OnlineSoftmaxArgmax`);
    unless ``right_pending`` is empty, also the refinement's neighbours: ``previous`` (the last slice),
    ``left``/``right`` (the winner's neighbours, ``-inf`` when missing) and ``right_pending`` (the winner is
    the last slice)."""
    refine = right_pending.shape[0] > 0
    for p in range(score.shape[0]):
        value, top = score[p], running_max[p]
        better = value > top
        new_top = value if better else top
        # One of the two exponents is 0, the other -|difference|: no overflow.
        running_sum[p] = running_sum[p] * _exp(top - new_top) + _exp(value - new_top)
        running_max[p] = new_top
        if better:
            index[p] = count
        if refine:
            if right_pending[p]:
                right[p] = value
            if better:
                left[p] = previous[p]
                right[p] = -np.inf
            right_pending[p] = better
            previous[p] = value


# Checks of the element-wise primitives (used by the tests) -------------------------------------------
@njit(**_JIT)
def transcendentals(values, tanh, sigmoid):
    """``tanh`` and ``sigmoid`` of float32 ``values`` with the kernels' approximations."""
    for i in range(values.shape[0]):
        tanh[i] = _tanh(values[i])
        sigmoid[i] = _sigmoid(values[i])


@njit(**_JIT)
def to_bfloat16_bits(values, bits):
    """The bfloat16 bit patterns of float32 ``values`` as the kernels round them."""
    for i in range(values.shape[0]):
        bits[i] = _to_bf16(values[i])
