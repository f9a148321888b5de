/* Fused stacked-LSTM forward and backward (BPTT) for the history encoder's training.
 *
 * One call runs every layer and every step of a batch of sequences and keeps only the top
 * layer's last hidden state, which is all the encoder uses:
 *
 *   a = W [x_t; h_{t-1}] + b,  gates (PyTorch order) i, f, g, o
 *   i = sig(a_i), f = sig(a_f), g = tanh(a_g), o = sig(a_o)
 *   c_t = f c_{t-1} + i g,     h_t = o tanh(c_t)              (h_0 = c_0 = 0)
 *
 * Layout: the inputs are row-major tensors (x [B][T][NI], h [B][NH]). The kernel cuts the
 * batch into tiles of V sequences and moves a tile's sequences into the SIMD lanes (arrays
 * [..][V]), so every multiply-add and every gate is a full vector operation even though the
 * layers are only 10 units wide. Tiles are split across OpenMP threads in contiguous
 * ranges; the weight gradient is summed per thread and lane, then reduced in a fixed order
 * (deterministic for a given thread count).
 *
 * The sizes come in as macros (T, NI, NH, NL, V, REAL_DOUBLE) so that every loop bound is a
 * compile-time constant. The parameters are nn.LSTM's own tensors; inside, they are packed
 * per layer l as [W_ih W_hh] row-major (4 NH x (in_l + NH)) followed by b_ih + b_hh (4 NH).
 */
#include <math.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif
#include <omp.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if REAL_DOUBLE
typedef double real;
typedef int64_t ibits;
#else
typedef float real;
typedef int32_t ibits;
#endif
/* One tile row: V = 64 / sizeof(real) lanes (a 512-bit vector; GCC splits it on AVX2).
 * Only the element alignment is assumed, so any tensor pointer is fine. */
typedef real vr __attribute__((vector_size(64), aligned(sizeof(real))));
typedef ibits vi __attribute__((vector_size(64)));
#define R(x) ((real)(x))
_Static_assert(sizeof(vr) == V * sizeof(real), "V must be the lanes of a 64-byte vector");

#define G (4 * NH)
#define K0 (NI + NH)
#define K1 (2 * NH)
#define WSIZE0 (G * K0 + G)
#define WSIZE1 (G * K1 + G)
#define WOFF(l) ((l) == 0 ? 0 : WSIZE0 + ((l) - 1) * WSIZE1)
#define WTOTAL (WSIZE0 + (NL - 1) * WSIZE1)
#define GB (G % 8 == 0 ? 8 : 4) /* gate rows per register block (G = 4 NH) */
#define KB 5 /* columns per register block */
/* per-tile cache, in rows of V: h, c and tanh c [T][NL][NH], activated gates [T][NL][G] */
#define HS_OFF(t, l) ((((t) * NL) + (l)) * NH)
#define GS_OFF(t, l) ((((t) * NL) + (l)) * G)
#define TILE_HC (T * NL * NH)
#define TILE_G (T * NL * G)
#define TILE_CACHE ((3 * TILE_HC + TILE_G) * V)
#define INLINE static inline __attribute__((always_inline))
#define MAX_THREADS 256

static const vr zeros[K1];

INLINE vr vsel(vi mask, vr a, vr b) { return (vr)((mask & (vi)a) | (~mask & (vi)b)); }

/* Clamp to [lo, hi]; NaN stays NaN. AVX-512's max/min return their second operand when
 * either is NaN, which is x here; the generic form compares false for NaN and keeps x. */
#if defined(__AVX512F__) && REAL_DOUBLE
#define VMAX(lo, x) ((vr)_mm512_max_pd((__m512d)(lo), (__m512d)(x)))
#define VMIN(hi, x) ((vr)_mm512_min_pd((__m512d)(hi), (__m512d)(x)))
#elif defined(__AVX512F__)
#define VMAX(lo, x) ((vr)_mm512_max_ps((__m512)(lo), (__m512)(x)))
#define VMIN(hi, x) ((vr)_mm512_min_ps((__m512)(hi), (__m512)(x)))
#else
#define VMAX(lo, x) vsel((x) < (lo), (lo), (x))
#define VMIN(hi, x) vsel((x) > (hi), (hi), (x))
#endif

/* exp of x clamped to [lo, hi], on whole vectors: e^x = 2^n e^r with n = round(x / ln 2)
 * (Cody-Waite: ln 2 in two parts, so r = x - n ln 2 is exact to the last bits) and a
 * polynomial for e^r, |r| <= ln2 / 2. Double: Taylor to r^13, relative error ~1e-16.
 * Float: a degree-5 minimax polynomial (fitted for relative error), ~2e-7 (1-2 ulp).
 * The result is p * 2^n, by AVX-512's scalef where present (one instruction) or by building
 * 2^n's exponent bits. NaN propagates. */
INLINE vr vexp_clamped(vr x, const real lo_, const real hi_) {
    x = VMIN((vr){} + hi_, VMAX((vr){} + lo_, x));
#if REAL_DOUBLE
    const vr n = (x * R(1.4426950408889634) + R(6755399441055744.0)) - R(6755399441055744.0);
    vr r = x - n * R(6.93145751953125e-1);
    r = r - n * R(1.42860682030941723212e-6);
    vr p = (vr){} + R(1.0 / 6227020800.0);
    p = p * r + R(1.0 / 479001600.0);
    p = p * r + R(1.0 / 39916800.0);
    p = p * r + R(1.0 / 3628800.0);
    p = p * r + R(1.0 / 362880.0);
    p = p * r + R(1.0 / 40320.0);
    p = p * r + R(1.0 / 5040.0);
    p = p * r + R(1.0 / 720.0);
    p = p * r + R(1.0 / 120.0);
    p = p * r + R(1.0 / 24.0);
    p = p * r + R(1.0 / 6.0);
    p = p * r + R(0.5);
    p = p * r + R(1.0);
    p = p * r + R(1.0);
#if defined(__AVX512F__)
    return (vr)_mm512_scalef_pd((__m512d)p, (__m512d)n);
#else
    return p * (vr)((__builtin_convertvector(n, vi) + 1023) << 52);
#endif
#else
    const vr n = (x * R(1.44269504) + R(12582912.0)) - R(12582912.0);
    vr r = x - n * R(0.693359375);
    r = r + n * R(2.12194440e-4);
    vr p = (vr){} + R(0.008290314642256214);
    p = p * r + R(0.04189793026104755);
    p = p * r + R(0.1666763620199091);
    p = p * r + R(0.49999149523354386);
    p = p * r + R(0.9999997071857702);
    p = p * r + R(1.0);
#if defined(__AVX512F__)
    return (vr)_mm512_scalef_ps((__m512)p, (__m512)n);
#else
    return p * (vr)((__builtin_convertvector(n, vi) + 127) << 23);
#endif
#endif
}

#if REAL_DOUBLE
INLINE vr vexp(vr x) { return vexp_clamped(x, R(-708.0), R(709.0)); }
#else
INLINE vr vexp(vr x) { return vexp_clamped(x, R(-87.0), R(88.0)); }
#endif

INLINE vr vsigmoid(vr x) { return R(1) / (R(1) + vexp(-x)); }

/* Two sigmoids for one division (divisions are the slowest vector op here):
 * 1 / (1 + e^-a) = (1 + e^-b) / ((1 + e^-a)(1 + e^-b)). In float the exponents are clamped
 * to +-40 so that the product cannot overflow; that moves sigmoid(x) for |x| > 40 by less
 * than 5e-18. Double keeps one exact division each. */
INLINE void vsigmoid2(vr a, vr b, vr *sa, vr *sb) {
#if REAL_DOUBLE
    *sa = vsigmoid(a);
    *sb = vsigmoid(b);
#else
    const vr da = R(1) + vexp_clamped(-a, R(-40.0), R(40.0));
    const vr db = R(1) + vexp_clamped(-b, R(-40.0), R(40.0));
    const vr r = R(1) / (da * db);
    *sa = db * r;
    *sb = da * r;
#endif
}

/* tanh x = 1 - 2 / (1 + e^{2x}): absolute error ~1 ulp of 1, exact limits at +-inf. */
INLINE vr vtanh(vr x) { return R(1) - R(2) / (R(1) + vexp(R(2) * x)); }

/* a[G] = b + W[:, :kin] xin + W[:, kin:] hp    (W row stride kw = kin + NH) */
INLINE void preact(const real *restrict wl, const int kin, const vr *restrict xin,
                   const vr *restrict hp, vr *restrict a) {
    const int kw = kin + NH;
    const real *bl = wl + G * kw;
    for (int g0 = 0; g0 < G; g0 += GB) {
        vr acc[GB];
        for (int gg = 0; gg < GB; ++gg) acc[gg] = (vr){} + bl[g0 + gg];
        for (int k = 0; k < kin; ++k) {
            const vr xv = xin[k];
            for (int gg = 0; gg < GB; ++gg) acc[gg] += wl[(g0 + gg) * kw + k] * xv;
        }
        for (int k = 0; k < NH; ++k) {
            const vr hv = hp[k];
            for (int gg = 0; gg < GB; ++gg) acc[gg] += wl[(g0 + gg) * kw + kin + k] * hv;
        }
        for (int gg = 0; gg < GB; ++gg) a[g0 + gg] = acc[gg];
    }
}

static void forward_tile(const real *restrict w, const vr *restrict xt, vr *restrict cache,
                         vr *restrict hout) {
    vr *hs = cache, *cs = cache + TILE_HC, *ts = cache + 2 * TILE_HC, *gs = cache + 3 * TILE_HC;
    vr a[G];
    for (int t = 0; t < T; ++t)
        for (int l = 0; l < NL; ++l) {
            const vr *hp = t > 0 ? hs + HS_OFF(t - 1, l) : zeros;
            const vr *cp = t > 0 ? cs + HS_OFF(t - 1, l) : zeros;
            if (l == 0)
                preact(w, NI, xt + t * NI, hp, a);
            else
                preact(w + WOFF(l), NH, hs + HS_OFF(t, l - 1), hp, a);
            vr *gl = gs + GS_OFF(t, l), *cl = cs + HS_OFF(t, l), *hl = hs + HS_OFF(t, l);
            vr *tl = ts + HS_OFF(t, l);
            for (int k = 0; k < NH; ++k) {
                vr ig, fg, sg, og;
                vsigmoid2(a[k], a[NH + k], &ig, &fg);
                vsigmoid2(R(2) * a[2 * NH + k], a[3 * NH + k], &sg, &og);
                const vr gg = R(2) * sg - R(1); /* tanh x = 2 sigmoid(2x) - 1 */
                const vr c = fg * cp[k] + ig * gg;
                const vr tc = vtanh(c);
                gl[k] = ig;
                gl[NH + k] = fg;
                gl[2 * NH + k] = gg;
                gl[3 * NH + k] = og;
                cl[k] = c;
                tl[k] = tc;
                hl[k] = og * tc;
            }
        }
    for (int k = 0; k < NH; ++k) hout[k] = hs[HS_OFF(T - 1, NL - 1) + k];
}

/* out[k] = sum_g W[g][k0 + k] da[g] for k < ncols    (W row stride kw), in column blocks of
 * up to TB accumulators: each da[g] is loaded once per block. */
#define TB 10
INLINE void transposed_product(const real *restrict wl, const int kw, const int k0,
                               const int ncols, const vr *restrict da, vr *restrict out) {
    for (int k = 0; k < ncols; k += TB) {
        const int nb = ncols - k < TB ? ncols - k : TB;
        vr acc[TB];
        for (int kk = 0; kk < nb; ++kk) acc[kk] = (vr){};
        for (int g = 0; g < G; ++g) {
            const vr d = da[g];
            for (int kk = 0; kk < nb; ++kk) acc[kk] += wl[g * kw + k0 + k + kk] * d;
        }
        for (int kk = 0; kk < nb; ++kk) out[k + kk] = acc[kk];
    }
}

/* acc[g][k0 + k] += sum_{t >= t0} da_t[g] x_t[k]: the weight gradient, kept per lane
 * (reduced over lanes once, at the end); da_t = da + t da_step, x_t = x + (t - t0) x_step. */
INLINE void outer_accumulate(const vr *restrict da, const int da_step, const vr *restrict x,
                             const int x_step, const int t0, const int kw, const int k0,
                             const int ncols, vr *restrict acc) {
    for (int g0 = 0; g0 < G; g0 += 4) {
        int k = 0;
        for (; k + KB <= ncols; k += KB) {
            vr s[4][KB];
            for (int gg = 0; gg < 4; ++gg)
                for (int kk = 0; kk < KB; ++kk) s[gg][kk] = (vr){};
            for (int t = t0; t < T; ++t) {
                const vr *dat = da + t * da_step + g0, *xt = x + (t - t0) * x_step + k;
                for (int gg = 0; gg < 4; ++gg)
                    for (int kk = 0; kk < KB; ++kk) s[gg][kk] += dat[gg] * xt[kk];
            }
            for (int gg = 0; gg < 4; ++gg)
                for (int kk = 0; kk < KB; ++kk) acc[(g0 + gg) * kw + k0 + k + kk] += s[gg][kk];
        }
        for (; k < ncols; ++k) {
            vr s[4] = {};
            for (int t = t0; t < T; ++t) {
                const vr *dat = da + t * da_step + g0, *xt = x + (t - t0) * x_step + k;
                for (int gg = 0; gg < 4; ++gg) s[gg] += dat[gg] * xt[0];
            }
            for (int gg = 0; gg < 4; ++gg) acc[(g0 + gg) * kw + k0 + k] += s[gg];
        }
    }
}

static void backward_tile(const real *restrict w, const vr *restrict xt,
                          const vr *restrict cache, const vr *restrict dhout,
                          vr *restrict dwacc, vr *restrict dxt, vr *restrict dabuf) {
    const vr *hs = cache, *cs = cache + TILE_HC, *ts = cache + 2 * TILE_HC;
    const vr *gs = cache + 3 * TILE_HC;
    vr dh_rec[NL][NH], dc_rec[NL][NH], dabove[NH];
    for (int l = 0; l < NL; ++l)
        for (int k = 0; k < NH; ++k) dh_rec[l][k] = dc_rec[l][k] = (vr){};
    for (int t = T - 1; t >= 0; --t) {
        for (int k = 0; k < NH; ++k) dabove[k] = t == T - 1 ? dhout[k] : (vr){};
        for (int l = NL - 1; l >= 0; --l) {
            const vr *gl = gs + GS_OFF(t, l), *tl = ts + HS_OFF(t, l);
            const vr *cp = t > 0 ? cs + HS_OFF(t - 1, l) : zeros;
            vr *da = dabuf + GS_OFF(t, l);
            for (int k = 0; k < NH; ++k) {
                const vr ig = gl[k], fg = gl[NH + k], gg = gl[2 * NH + k], og = gl[3 * NH + k];
                const vr tc = tl[k];
                const vr dh = dabove[k] + dh_rec[l][k];
                const vr dc = dc_rec[l][k] + dh * og * (R(1) - tc * tc);
                dc_rec[l][k] = dc * fg;
                da[k] = dc * gg * ig * (R(1) - ig);
                da[NH + k] = dc * cp[k] * fg * (R(1) - fg);
                da[2 * NH + k] = dc * ig * (R(1) - gg * gg);
                da[3 * NH + k] = dh * tc * og * (R(1) - og);
            }
            if (l == 0) {
                transposed_product(w, K0, NI, NH, da, dh_rec[0]);
                if (dxt) transposed_product(w, K0, 0, NI, da, dxt + t * NI);
            } else {
                const real *wl = w + WOFF(l);
                transposed_product(wl, K1, NH, NH, da, dh_rec[l]);
                transposed_product(wl, K1, 0, NH, da, dabove);
            }
        }
    }
    /* weight and bias gradients of this tile, per lane */
    for (int l = 0; l < NL; ++l) {
        const int kin = l == 0 ? NI : NH, kw = kin + NH;
        vr *acc = dwacc + WOFF(l);
        const vr *da = dabuf + GS_OFF(0, l);
        if (l == 0)
            outer_accumulate(da, NL * G, xt, NI, 0, K0, 0, NI, acc);
        else
            outer_accumulate(da, NL * G, hs + HS_OFF(0, l - 1), NL * NH, 0, K1, 0, NH, acc);
        /* the recurrent input of step t >= 1 is h_{t-1} = hs(t - 1, l) */
        outer_accumulate(da, NL * G, hs + HS_OFF(0, l), NL * NH, 1, kw, kin, NH, acc);
        vr *bacc = acc + G * kw;
        for (int t = 0; t < T; ++t)
            for (int g = 0; g < G; ++g) bacc[g] += da[t * NL * G + g];
    }
}

/* Tile transposes: the sequences b0 .. b0 + n - 1 of a row-major [B][width] array to and
 * from rows of lanes [width][V] (lanes past the batch's end read as zero). A few thousand
 * scalar moves per tile, against some 10^5 vector operations of the tile's recurrence. */
static void gather_tile(const real *restrict x, const int n, const int width, vr *restrict xt) {
    for (int i = 0; i < width; ++i) xt[i] = (vr){};
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < width; ++i) xt[i][j] = x[(size_t)j * width + i];
}

static void scatter_tile(const vr *restrict xt, const int n, const int width, real *restrict x) {
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < width; ++i) x[(size_t)j * width + i] = xt[i][j];
}

/* The input tile, normalised on the way in: xt[t][i] = (x[t][i] - mean[i]) * inv_std[i]. */
static void gather_inputs(const real *restrict x, const int n, const real *restrict mean,
                          const real *restrict inv_std, vr *restrict xt) {
    for (int i = 0; i < T * NI; ++i) xt[i] = (vr){};
    for (int j = 0; j < n; ++j)
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < NI; ++i)
                xt[t * NI + i][j] = (x[((size_t)j * T + t) * NI + i] - mean[i]) * inv_std[i];
}

/* nn.LSTM's parameters (per layer: weight_ih, weight_hh, bias_ih, bias_hh) to the kernel's
 * weight vector: per layer [W_ih W_hh] row-major (G x kw), then b_ih + b_hh. */
static void pack_weights(const real *const *params, real *restrict w) {
    for (int l = 0; l < NL; ++l) {
        const int kin = l == 0 ? NI : NH, kw = kin + NH;
        const real *wih = params[4 * l], *whh = params[4 * l + 1];
        const real *bih = params[4 * l + 2], *bhh = params[4 * l + 3];
        real *wl = w + WOFF(l);
        for (int g = 0; g < G; ++g) {
            for (int k = 0; k < kin; ++k) wl[g * kw + k] = wih[g * kin + k];
            for (int k = 0; k < NH; ++k) wl[g * kw + kin + k] = whh[g * NH + k];
            wl[G * kw + g] = bih[g] + bhh[g];
        }
    }
}

/* The inverse for gradients: both biases get the gradient of their sum. */
static void unpack_grads(const real *restrict dw, real *const *grads) {
    for (int l = 0; l < NL; ++l) {
        const int kin = l == 0 ? NI : NH, kw = kin + NH;
        real *gih = grads[4 * l], *ghh = grads[4 * l + 1];
        real *gbih = grads[4 * l + 2], *gbhh = grads[4 * l + 3];
        const real *dl = dw + WOFF(l);
        for (int g = 0; g < G; ++g) {
            for (int k = 0; k < kin; ++k) gih[g * kin + k] = dl[g * kw + k];
            for (int k = 0; k < NH; ++k) ghh[g * NH + k] = dl[g * kw + kin + k];
            gbih[g] = gbhh[g] = dl[G * kw + g];
        }
    }
}

typedef struct {
    int begin, end, batch;
    const real *w, *x, *mean, *inv_std, *dhout;
    real *hout, *dx;
    vr *cache, *dwacc, *dabuf;
} job;

static int tile_rows(const job *jb, int b) {
    const int n = jb->batch - b * V;
    return n < V ? n : V;
}

static void forward_job(const job *jb) {
    vr xt[T * NI], hout[NH];
    for (int b = jb->begin; b < jb->end; ++b) {
        const int n = tile_rows(jb, b);
        gather_inputs(jb->x + (size_t)b * V * T * NI, n, jb->mean, jb->inv_std, xt);
        forward_tile(jb->w, xt, jb->cache + (size_t)b * TILE_CACHE / V, hout);
        scatter_tile(hout, n, NH, jb->hout + (size_t)b * V * NH);
    }
}

static void backward_job(const job *jb) {
    vr xt[T * NI], dxt[T * NI], dhout[NH];
    for (int b = jb->begin; b < jb->end; ++b) {
        const int n = tile_rows(jb, b);
        gather_inputs(jb->x + (size_t)b * V * T * NI, n, jb->mean, jb->inv_std, xt);
        gather_tile(jb->dhout + (size_t)b * V * NH, n, NH, dhout);
        backward_tile(jb->w, xt, jb->cache + (size_t)b * TILE_CACHE / V, dhout, jb->dwacc,
                      jb->dx ? dxt : NULL, jb->dabuf);
        if (!jb->dx) continue;
        /* d/dx of the raw input: the normalisation's 1 / std on each column */
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < NI; ++i) dxt[t * NI + i] *= jb->inv_std[i];
        scatter_tile(dxt, n, T * NI, jb->dx + (size_t)b * V * T * NI);
    }
}

/* Runs fn over [0, ntiles) in nthreads contiguous parts on OpenMP threads. Linked against
 * the process's libgomp (PyTorch's own), so these are torch's intra-op workers, not a second
 * pool fighting it for the cores. The partition depends only on nthreads, and every part
 * runs even if OpenMP grants fewer threads: the result is the same either way. */
static void run_jobs(void (*fn)(const job *), job *jobs, int ntiles, int nthreads) {
    for (int i = 0; i < nthreads; ++i) {
        jobs[i].begin = (int)((long)ntiles * i / nthreads);
        jobs[i].end = (int)((long)ntiles * (i + 1) / nthreads);
    }
    if (nthreads == 1) {
        fn(&jobs[0]);
        return;
    }
#pragma omp parallel num_threads(nthreads)
    {
        const int nt = omp_get_num_threads();
        for (int i = omp_get_thread_num(); i < nthreads; i += nt) fn(&jobs[i]);
    }
}

static int clamp_threads(int nthreads, int ntiles) {
    if (nthreads > ntiles) nthreads = ntiles;
    if (nthreads > MAX_THREADS) nthreads = MAX_THREADS;
    return nthreads < 1 ? 1 : nthreads;
}

int lstm_sizes(int *out) {
    out[0] = T, out[1] = NI, out[2] = NH, out[3] = NL, out[4] = V;
    out[5] = WTOTAL, out[6] = TILE_CACHE, out[7] = (int)sizeof(real);
    return 0;
}

static int tiles_of(int batch) { return (batch + V - 1) / V; }

/* 1 / std (or ones, and zero mean, when no statistics are given). */
static void normalisation(const real *mean, const real *std, real *m, real *inv_std) {
    for (int i = 0; i < NI; ++i) {
        m[i] = mean ? mean[i] : R(0);
        inv_std[i] = std ? R(1) / std[i] : R(1);
    }
}

/* x [batch][T][NI], normalised as (x - mean) / std (each NI, or NULL) -> hout [batch][NH];
 * cache [ceil(batch / V)][TILE_CACHE] for backward. params: nn.LSTM's 4 NL tensors. */
int lstm_forward(int batch, const real *const *params, const real *mean, const real *std,
                 const real *x, real *cache, real *hout, int nthreads) {
    const int ntiles = tiles_of(batch);
    nthreads = clamp_threads(nthreads, ntiles);
    real m[NI], s[NI];
    normalisation(mean, std, m, s);
    real *w = malloc(WTOTAL * sizeof(real));
    if (!w) return -1;
    pack_weights(params, w);
    job jobs[MAX_THREADS];
    for (int i = 0; i < nthreads; ++i)
        jobs[i] = (job){.batch = batch,
                        .w = w,
                        .x = x,
                        .mean = m,
                        .inv_std = s,
                        .hout = hout,
                        .cache = (vr *)cache};
    run_jobs(forward_job, jobs, ntiles, nthreads);
    free(w);
    return 0;
}

/* dhout [batch][NH] -> grads (nn.LSTM's 4 NL tensors, overwritten) and dx [batch][T][NI]
 * of the raw input (or NULL). */
int lstm_backward(int batch, const real *const *params, const real *mean, const real *std,
                  const real *x, const real *cache, const real *dhout, real *const *grads,
                  real *dx, int nthreads) {
    const int ntiles = tiles_of(batch);
    nthreads = clamp_threads(nthreads, ntiles);
    real m[NI], s[NI];
    normalisation(mean, std, m, s);
    const size_t per_thread = (size_t)WTOTAL + TILE_G; /* rows: weight accumulators, da */
    vr *scratch = calloc((size_t)nthreads * per_thread, sizeof(vr));
    real *w = malloc(2 * WTOTAL * sizeof(real)), *dw = w + WTOTAL;
    if (!scratch || !w) {
        free(scratch);
        free(w);
        return -1;
    }
    pack_weights(params, w);
    job jobs[MAX_THREADS];
    for (int i = 0; i < nthreads; ++i)
        jobs[i] = (job){.batch = batch,
                        .w = w,
                        .x = x,
                        .mean = m,
                        .inv_std = s,
                        .dhout = dhout,
                        .dx = dx,
                        .cache = (vr *)cache,
                        .dwacc = scratch + i * per_thread,
                        .dabuf = scratch + i * per_thread + WTOTAL};
    run_jobs(backward_job, jobs, ntiles, nthreads);
    for (int n = 0; n < WTOTAL; ++n) {
        real sum = 0;
        for (int i = 0; i < nthreads; ++i)
            for (int j = 0; j < V; ++j) sum += jobs[i].dwacc[n][j];
        dw[n] = sum;
    }
    unpack_grads(dw, grads);
    free(scratch);
    free(w);
    return 0;
}
