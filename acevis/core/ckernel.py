"""Small C kernels for the TSDF's inner loops (ray marching, integration), compiled on first use.

The loops that torch can only express as large temporaries (a ray march materialises every sample
of every ray; an integration every voxel's projection) run here as plain C over numpy buffers,
loaded with :mod:`ctypes` (which releases the GIL, so callers split rays over threads). The source
is compiled once per machine with the system C compiler (``$CC``, else ``cc``) into
``$ACEVIS_KERNEL_CACHE`` (default ``~/.cache/acevis/kernels``) under a name that hashes the source
and flags. The arithmetic follows torch's float32 CPU kernels operation by operation (no fused
multiply-adds, no fast-math), so the results equal the torch code they replace (tested).

Without a compiler, or with ``ACEVIS_CKERNEL=0``, :func:`kernels` returns None and callers use
their torch code (the reference the kernels are tested against).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CFLAGS = ["-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno", "-fno-strict-aliasing"]
ENV_SWITCH = "ACEVIS_CKERNEL"

SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

/* ---- chessboard distance field: the number of cells (L-infinity) to the nearest seed cell, capped at 255.
   Two raster passes over the 13 preceding / following neighbours (exact for unit weights), on a copy
   padded by one cell of 255 so that no neighbour needs a bounds test. work: (n0+2)(n1+2)(n2+2) bytes. */
void chessboard_distance(const uint8_t *seed, uint8_t *dist, uint8_t *work, int64_t n0, int64_t n1, int64_t n2) {
    int64_t p1 = n2 + 2, p0 = (n1 + 2) * p1;
    memset(work, 255, (size_t)((n0 + 2) * p0));
    for (int64_t i = 0; i < n0; i++) for (int64_t j = 0; j < n1; j++) for (int64_t k = 0; k < n2; k++)
        work[(i + 1) * p0 + (j + 1) * p1 + k + 1] = seed[(i * n1 + j) * n2 + k] ? 0 : 255;
    int64_t off[13];
    int m = 0;
    for (int di = -1; di <= 0; di++) for (int dj = -1; dj <= 1; dj++) for (int dk = -1; dk <= 1; dk++) {
        if (di == 0 && (dj > 0 || (dj == 0 && dk >= 0))) continue;
        off[m++] = di * p0 + dj * p1 + dk;
    }
    for (int pass = 0; pass < 2; pass++) {
        int64_t sgn = pass == 0 ? 1 : -1;
        for (int64_t ii = 0; ii < n0; ii++) {
            int64_t i = pass == 0 ? ii : n0 - 1 - ii;
            for (int64_t jj = 0; jj < n1; jj++) {
                int64_t j = pass == 0 ? jj : n1 - 1 - jj;
                uint8_t *row = work + (i + 1) * p0 + (j + 1) * p1 + 1;
                for (int64_t kk = 0; kk < n2; kk++) {
                    int64_t k = pass == 0 ? kk : n2 - 1 - kk;
                    uint8_t *q = row + k;
                    int best = *q;
                    if (best == 0) continue;
                    for (int c = 0; c < 13; c++) {
                        int v = q[sgn * off[c]] + 1;
                        if (v < best) best = v;
                    }
                    *q = (uint8_t)(best > 255 ? 255 : best);
                }
            }
        }
    }
    for (int64_t i = 0; i < n0; i++) for (int64_t j = 0; j < n1; j++)
        memcpy(dist + (i * n1 + j) * n2, work + (i + 1) * p0 + (j + 1) * p1 + 1, (size_t)n2);
}

/* Seeds of the skip field: voxels observed with tsdf < 1e-20 (nearest: the R^3 voxels), or the
   (R+1)^3 cells of 2x2x2 corner blocks with such a voxel among their in-bounds corners (cell c spans
   voxels c - 1, c per axis). */
void skip_seeds(const float *tsdf, const float *weight, int64_t R, int trilinear, uint8_t *seed) {
    if (!trilinear) {
        for (int64_t q = 0; q < R * R * R; q++) seed[q] = weight[q] > 0.0f && tsdf[q] < 1e-20f;
        return;
    }
    int64_t n = R + 1;
    memset(seed, 0, (size_t)(n * n * n));
    for (int64_t i = 0; i < R; i++) for (int64_t j = 0; j < R; j++) for (int64_t k = 0; k < R; k++) {
        int64_t q = (i * R + j) * R + k;
        if (!(weight[q] > 0.0f && tsdf[q] < 1e-20f)) continue;
        for (int64_t a = i; a <= i + 1; a++) for (int64_t b = j; b <= j + 1; b++)
            for (int64_t c = k; c <= k + 1; c++) seed[(a * n + b) * n + c] = 1;
    }
}

/* TSDF integration of B depth frames (B, H, W) into voxels with centres (N, 3) (task frame), as
   acevis.core.tsdf.TSDFVolume.integrate computes it in torch: each voxel projected into each frame
   (T_cam_task (B, 4, 4) row-major), the depth at the nearest pixel (round half to even), the signed
   distance along the ray over trunc clamped to 1, observations with sdf >= -trunc averaged into
   the running mean with weight 1 each. Reads tsdf0/weight0, writes tsdf1/weight1 (may alias). */
static inline float round_half_even(float x) {
    /* torch.round for |x| < 2^22 (adding and removing 1.5 * 2^23 rounds to the nearest integer, ties to
       even, in the default rounding mode); larger values are far outside any image */
    if (!(fabsf(x) < 4194304.0f)) return x;
    float y = x + 12582912.0f;  /* no fast-math: the compiler keeps both roundings */
    return y - 12582912.0f;
}

void tsdf_integrate(const float *depth, int64_t B, int64_t H, int64_t W, const float *T, const float *centres,
                    int64_t N, float fx, float fy, float cx, float cy, float max_depth, float trunc,
                    const float *tsdf0, const float *weight0, float *tsdf1, float *weight1, float *aw, float *av) {
    memset(aw, 0, (size_t)N * sizeof(float));
    memset(av, 0, (size_t)N * sizeof(float));
    for (int64_t b = 0; b < B; b++) {  /* frame by frame: one image in cache; the sums keep the order of b */
        const float *M = T + 16 * b;
        const float *img = depth + b * H * W;
        for (int64_t q = 0; q < N; q++) {
            float c0 = centres[3 * q], c1 = centres[3 * q + 1], c2 = centres[3 * q + 2];
            float z = M[8] * c0 + M[9] * c1 + M[10] * c2 + M[11];
            if (!(z > 1e-6f)) continue;
            float p0 = M[0] * c0 + M[1] * c1 + M[2] * c2 + M[3];
            float p1 = M[4] * c0 + M[5] * c1 + M[6] * c2 + M[7];
            float x_n = p0 / z, y_n = p1 / z;
            float uf = round_half_even(x_n * fx + cx), vf = round_half_even(y_n * fy + cy);
            if (!(uf >= 0.0f && uf < (float)W && vf >= 0.0f && vf < (float)H)) continue;
            float ds = img[(int64_t)vf * W + (int64_t)uf];
            if (!(ds > 1e-3f && ds < max_depth)) continue;
            float sdf = (ds - z) * sqrtf(1.0f + x_n * x_n + y_n * y_n);
            if (!(sdf >= -trunc)) continue;
            float obs = sdf / trunc;
            aw[q] += 1.0f;
            av[q] += obs > 1.0f ? 1.0f : obs;
        }
    }
    for (int64_t q = 0; q < N; q++) {
        float w0 = weight0[q], t0 = tsdf0[q];
        float w1 = w0 + aw[q];
        tsdf1[q] = aw[q] > 0.0f ? (t0 * w0 + av[q]) / (w1 < 1.0f ? 1.0f : w1) : t0;
        weight1[q] = w1;
    }
}

/* What validate_depth checks, in one pass over n float32 pixels of frames (F, H, W): out[0] = pixels that
   are NaN or inf, out[1] = negative pixels, out[2] = the valid (> 0) pixels of the [..., ::4, ::4]
   subsample, out[3] = of those <= hi, out[4] = of those < lo; *minimum = the smallest finite value. */
void depth_stats(const float *d, int64_t F, int64_t H, int64_t W, float lo, float hi, int64_t *out, float *minimum) {
    int64_t bad = 0, neg = 0, valid = 0, le_hi = 0, lt_lo = 0;
    float mn = INFINITY;
    for (int64_t f = 0; f < F; f++) for (int64_t v = 0; v < H; v++) {
        const float *row = d + (f * H + v) * W;
        int sub = (v % 4) == 0;
        for (int64_t u = 0; u < W; u++) {
            float x = row[u];
            if (!isfinite(x)) { bad++; continue; }
            if (x < mn) mn = x;
            if (x < 0.0f) neg++;
            if (sub && (u % 4) == 0 && x > 0.0f) {
                valid++;
                le_hi += x <= hi;
                lt_lo += x < lo;
            }
        }
    }
    out[0] = bad; out[1] = neg; out[2] = valid; out[3] = le_hi; out[4] = lt_lo;
    *minimum = mn;
}

static inline float unnormalize_border(float coord, int64_t size) {
    /* grid_sampler_compute_source_index: align_corners=False, padding_mode="border" */
    float x = ((coord + 1.0f) * (float)size - 1.0f) / 2.0f;
    float hi = (float)(size - 1);
    x = x > 0.0f ? x : 0.0f;  /* clip_coordinates: min(size - 1, max(x, 0)) */
    return x < hi ? x : hi;
}

/* One point (x -> W, y -> H, z -> D) of a (G, G, G) grid, bilinear, border, align_corners=False, in
   ATen's grid_sampler_3d_cpu_impl order. */
static inline float grid_border_at(const float *g, int64_t G, float px, float py, float pz) {
    float ix = unnormalize_border(px * 2.0f, G), iy = unnormalize_border(py * 2.0f, G), iz = unnormalize_border(pz * 2.0f, G);
    int64_t x0 = (int64_t)floorf(ix), y0 = (int64_t)floorf(iy), z0 = (int64_t)floorf(iz);
    int64_t x1 = x0 + 1, y1 = y0 + 1, z1 = z0 + 1;
    float tnw = ((float)x1 - ix) * ((float)y1 - iy) * ((float)z1 - iz);
    float tne = (ix - (float)x0) * ((float)y1 - iy) * ((float)z1 - iz);
    float tsw = ((float)x1 - ix) * (iy - (float)y0) * ((float)z1 - iz);
    float tse = (ix - (float)x0) * (iy - (float)y0) * ((float)z1 - iz);
    float bnw = ((float)x1 - ix) * ((float)y1 - iy) * (iz - (float)z0);
    float bne = (ix - (float)x0) * ((float)y1 - iy) * (iz - (float)z0);
    float bsw = ((float)x1 - ix) * (iy - (float)y0) * (iz - (float)z0);
    float bse = (ix - (float)x0) * (iy - (float)y0) * (iz - (float)z0);
    int xin = x1 < G, yin = y1 < G, zin = z1 < G;
    float acc = 0.0f;
    acc += g[(z0 * G + y0) * G + x0] * tnw;
    if (xin) acc += g[(z0 * G + y0) * G + x1] * tne;
    if (yin) acc += g[(z0 * G + y1) * G + x0] * tsw;
    if (xin && yin) acc += g[(z0 * G + y1) * G + x1] * tse;
    if (zin) acc += g[(z1 * G + y0) * G + x0] * bnw;
    if (zin && xin) acc += g[(z1 * G + y0) * G + x1] * bne;
    if (zin && yin) acc += g[(z1 * G + y1) * G + x0] * bsw;
    if (zin && xin && yin) acc += g[(z1 * G + y1) * G + x1] * bse;
    return acc;
}

/* F.grid_sample(grid (B, 1, G, G, G), points * 2, bilinear, border, align_corners=False) at points
   (B, N, 3), as ATen computes it: out (B, N). */
void grid_sample_border(const float *grid, int64_t B, int64_t G, const float *pts, int64_t N, float *out) {
    int64_t plane = G * G * G;
    for (int64_t b = 0; b < B; b++) {
        const float *g = grid + b * plane;
        for (int64_t n = 0; n < N; n++) {
            const float *p = pts + 3 * (b * N + n);
            out[b * N + n] = grid_border_at(g, G, p[0], p[1], p[2]);
        }
    }
}

/* The 3 x C bilinear features (plane, channel) of point p from the plane_table rows tab of one volume
   (3 (R+1)^2 rows of C): grid_sample's bilinear, align_corners=False, border. The 4 corners are summed
   in embedding_bag's order with fused multiply-adds (fbgemm's kernel). Inlined where C is a constant
   (the loops unroll). */
static inline __attribute__((always_inline)) void triplane_point(const float *tab, int64_t R, int64_t C,
                                                                 const float *p, float *acc) {
    int64_t S = R + 1;
    float half = (float)(R - 1) * 0.5f, top = (float)(R - 1), Rf = (float)R;
    float f[3], g[3];
    int64_t i0[3];
    for (int a = 0; a < 3; a++) {
        float x = p[a] * Rf + half;
        x = x > 0.0f ? x : 0.0f;
        x = x < top ? x : top;
        float fl = floorf(x);
        i0[a] = (int64_t)fl;
        f[a] = x - fl;
        g[a] = 1.0f - f[a];
    }
    int64_t base[3] = {i0[0] * S + i0[1], S * S + i0[0] * S + i0[2], 2 * S * S + i0[1] * S + i0[2]};
    /* plane (rows a, columns c): corners (r0 c0, r0 c1, r1 c0, r1 c1) = (ga gc, ga fc, fa gc, fa fc) */
    const int ra[3] = {0, 0, 1}, ca[3] = {1, 2, 2};
    for (int pl = 0; pl < 3; pl++) {
        float w0 = g[ra[pl]] * g[ca[pl]], w1 = g[ra[pl]] * f[ca[pl]];
        float w2 = f[ra[pl]] * g[ca[pl]], w3 = f[ra[pl]] * f[ca[pl]];
        const float *r0 = tab + base[pl] * C, *r1 = r0 + C, *r2 = r0 + S * C, *r3 = r2 + C;
        float *a = acc + pl * C;
        for (int64_t c = 0; c < C; c++) {
            float v = fmaf(w0, r0[c], 0.0f);
            v = fmaf(w1, r1[c], v);
            v = fmaf(w2, r2[c], v);
            a[c] = fmaf(w3, r3[c], v);
        }
    }
}

/* o = max(o, a) elementwise over n, NaN winning (torch.amax) */
static inline __attribute__((always_inline)) void max_into(float *o, const float *a, int64_t n) {
    for (int64_t c = 0; c < n; c++) o[c] = a[c] > o[c] || a[c] != a[c] ? a[c] : o[c];
}

/* Tri-plane point features as acevis.core.model.encoder.sample_triplane computes them (grid_sample's
   bilinear, align_corners=False, border, over plane_table's padded rows), for points (B, N, 3):
   out (B, N / group, 3, C) = the max over each run of `group` consecutive points (1: the features
   themselves). table: (B * 3 * (R+1)^2, C). */
void triplane_sample(const float *table, int64_t B, int64_t R, int64_t C, const float *pts, int64_t N, int64_t group,
                     float *out) {
    int64_t S = R + 1;
    float acc[3 * 256];
    for (int64_t b = 0; b < B; b++) {
        const float *tab = table + b * 3 * S * S * C;
        for (int64_t n = 0; n < N; n++) {
            const float *p = pts + 3 * (b * N + n);
            float *o = out + ((b * N + n) / group) * 3 * C;
            if ((n % group) == 0) {
                triplane_point(tab, R, C, p, o);
            } else {
                triplane_point(tab, R, C, p, acc);
                max_into(o, acc, 3 * C);
            }
        }
    }
}

/* sample_triplane's features of points (N, 3) on one volume (table: its plane_table rows) as rows of a
   matrix: out[n * ld .. n * ld + 3C) = point n's (plane, channel) features; the other columns untouched. */
void triplane_rows(const float *table, int64_t R, int64_t C, const float *pts, int64_t N, float *out, int64_t ld) {
    for (int64_t n = 0; n < N; n++) {
        if (C == 32)
            triplane_point(table, R, 32, pts + 3 * n, out + n * ld);
        else
            triplane_point(table, R, C, pts + 3 * n, out + n * ld);
    }
}

static inline void normalize3(const float *a, float *o) {  /* F.normalize (eps 1e-12) */
    float n = sqrtf(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    n = n > 1e-12f ? n : 1e-12f;
    o[0] = a[0] / n; o[1] = a[1] / n; o[2] = a[2] / n;
}

static inline void cross3(const float *a, const float *b, float *o) {
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

static inline __attribute__((always_inline)) void grasp_row(const float *tab, int64_t R, int64_t C, const float *cen,
                                                            const float *view, int64_t n_ray, float t_min, float t_step,
                                                            float h, float *row) {
    int64_t D = 3 * C;
    float v1[3], v[3], v3[3], e[3], y0r[3], y0[3], x0[3], q[3];
    float acc[3 * 256];
    /* the normalisations of the torch code, in its order: GraspDecoder.features, ray_and_cuboid_points,
       reference_axes_torch */
    normalize3(view, v1);
    normalize3(v1, v);
    normalize3(v, v3);
    e[0] = fabsf(v3[0]) > 0.9f ? 0.0f : 1.0f;  /* +x, or +y near +-x */
    e[1] = 1.0f - e[0];
    e[2] = 0.0f;
    cross3(v3, e, y0r);
    normalize3(y0r, y0);
    cross3(y0, v3, x0);
    row[0] = v1[0]; row[1] = v1[1]; row[2] = v1[2];
    float *ray = row + 3, *geo = row + 3 + D;
    for (int64_t k = 0; k < n_ray; k++) {
        float t = t_step * (float)k + t_min;
        for (int a = 0; a < 3; a++) q[a] = cen[a] + t * v[a];
        if (k == 0) {
            triplane_point(tab, R, C, q, ray);
        } else {
            triplane_point(tab, R, C, q, acc);
            max_into(ray, acc, D);
        }
    }
    int j = 0;
    for (int sx = -1; sx <= 1; sx += 2) for (int sy = -1; sy <= 1; sy += 2) for (int sz = -1; sz <= 1; sz += 2, j++) {
        float a0 = (float)sx * h, a1 = (float)sy * h, a2 = (float)sz * h;
        for (int a = 0; a < 3; a++) q[a] = cen[a] + ((a0 * x0[a] + a1 * y0[a]) + a2 * v[a]);
        triplane_point(tab, R, C, q, geo + j * D);
    }
    triplane_point(tab, R, C, cen, geo + 8 * D);
}

/* The grasp decoder's input rows, acevis.core.model.grasp_decoder.GraspDecoder.features fused into one
   pass (no point, index or weight tensors, no concatenation): for M queries with centres and views
   (M, 3) (normalised task frame) on one volume (table: its plane_table rows), row m of out (M, ld) =
   [v (3), C_ray (3C): the max over the n_ray approach-ray samples c + (t_min + k t_step) v, C_geo
   (9 x 3C): the 8 vertices of the view-aligned cube of half-side h (signs of x0, y0, v, the last
   fastest) then the centre, each (plane, channel)]. The points' arithmetic follows the torch code's;
   the sums of the cuboid frame may round differently from its matmul (1 ulp of a point). */
void grasp_features(const float *table, int64_t R, int64_t C, const float *centres, const float *views, int64_t M,
                    int64_t n_ray, float t_min, float t_step, float h, float *out, int64_t ld) {
    for (int64_t m = 0; m < M; m++) {
        if (C == 32)
            grasp_row(table, R, 32, centres + 3 * m, views + 3 * m, n_ray, t_min, t_step, h, out + m * ld);
        else
            grasp_row(table, R, C, centres + 3 * m, views + 3 * m, n_ray, t_min, t_step, h, out + m * ld);
    }
}

static inline float linspace_at(float a, float b, int64_t n, int64_t i) {
    /* torch.linspace: start + i * step in the first half, end - (n - 1 - i) * step in the second */
    if (n == 1) return a;
    float step = (b - a) / (float)(n - 1);
    return i < n / 2 ? a + step * (float)i : b - step * (float)(n - 1 - i);
}

/* NeuS weights of samples t (S) with sdf values s at sharpness inv_s: w (S - 1), as
   acevis.core.model.render.alpha_to_weights(neus_alpha(...)). */
static void neus_weights(const float *s, int64_t S, float inv_s, float *w) {
    float trans = 1.0f;
    float prev = 1.0f / (1.0f + expf(-(s[0] * inv_s)));
    for (int64_t j = 0; j + 1 < S; j++) {
        float nxt = 1.0f / (1.0f + expf(-(s[j + 1] * inv_s)));
        float alpha = (prev - nxt + 1e-5f) / (prev + 1e-5f);
        alpha = alpha < 0.0f ? 0.0f : (alpha > 1.0f ? 1.0f : alpha);
        w[j] = alpha * trans;
        trans = trans * (1.0f - alpha + 1e-7f);
        prev = nxt;
    }
}

#if defined(__AVX2__)
#include <immintrin.h>

/* The AVX2 twin of grid_border_at for 8 points: the same operations lane by lane (IEEE division,
   no fused multiply-adds, the corners summed in the same order; a corner outside the grid adds 0). */
static inline __m256 grid_border_at8(const float *g, int64_t G, __m256 px, __m256 py, __m256 pz) {
    const __m256 one = _mm256_set1_ps(1.0f), two = _mm256_set1_ps(2.0f), zero = _mm256_setzero_ps();
    const __m256 size = _mm256_set1_ps((float)G), hi = _mm256_set1_ps((float)(G - 1));
    __m256 c[3] = {_mm256_mul_ps(px, two), _mm256_mul_ps(py, two), _mm256_mul_ps(pz, two)};
    __m256 i[3], f0[3], f1[3];
    __m256i q0[3];
    for (int a = 0; a < 3; a++) {
        __m256 x = _mm256_div_ps(_mm256_sub_ps(_mm256_mul_ps(_mm256_add_ps(c[a], one), size), one), two);
        x = _mm256_min_ps(_mm256_max_ps(x, zero), hi);  /* x > 0 ? x : 0, then x < hi ? x : hi */
        i[a] = x;
        f0[a] = _mm256_floor_ps(x);
        f1[a] = _mm256_add_ps(f0[a], one);
        q0[a] = _mm256_cvttps_epi32(f0[a]);
    }
    __m256 ax = _mm256_sub_ps(f1[0], i[0]), bx = _mm256_sub_ps(i[0], f0[0]);
    __m256 ay = _mm256_sub_ps(f1[1], i[1]), by = _mm256_sub_ps(i[1], f0[1]);
    __m256 az = _mm256_sub_ps(f1[2], i[2]), bz = _mm256_sub_ps(i[2], f0[2]);
    __m256 w[8] = {_mm256_mul_ps(_mm256_mul_ps(ax, ay), az), _mm256_mul_ps(_mm256_mul_ps(bx, ay), az),
                   _mm256_mul_ps(_mm256_mul_ps(ax, by), az), _mm256_mul_ps(_mm256_mul_ps(bx, by), az),
                   _mm256_mul_ps(_mm256_mul_ps(ax, ay), bz), _mm256_mul_ps(_mm256_mul_ps(bx, ay), bz),
                   _mm256_mul_ps(_mm256_mul_ps(ax, by), bz), _mm256_mul_ps(_mm256_mul_ps(bx, by), bz)};
    const __m256i Gv = _mm256_set1_epi32((int)G), onei = _mm256_set1_epi32(1);
    __m256i xin = _mm256_cmpgt_epi32(Gv, _mm256_add_epi32(q0[0], onei));
    __m256i yin = _mm256_cmpgt_epi32(Gv, _mm256_add_epi32(q0[1], onei));
    __m256i zin = _mm256_cmpgt_epi32(Gv, _mm256_add_epi32(q0[2], onei));
    __m256i base = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_add_epi32(_mm256_mullo_epi32(q0[2], Gv), q0[1]), Gv), q0[0]);
    __m256i dy = Gv, dz = _mm256_set1_epi32((int)(G * G));
    __m256i idx[8] = {base, _mm256_add_epi32(base, onei), _mm256_add_epi32(base, dy),
                      _mm256_add_epi32(_mm256_add_epi32(base, dy), onei), _mm256_add_epi32(base, dz),
                      _mm256_add_epi32(_mm256_add_epi32(base, dz), onei), _mm256_add_epi32(_mm256_add_epi32(base, dz), dy),
                      _mm256_add_epi32(_mm256_add_epi32(_mm256_add_epi32(base, dz), dy), onei)};
    __m256i all = _mm256_set1_epi32(-1);
    __m256i m[8] = {all, xin, yin, _mm256_and_si256(xin, yin), zin, _mm256_and_si256(zin, xin),
                    _mm256_and_si256(zin, yin), _mm256_and_si256(_mm256_and_si256(zin, xin), yin)};
    __m256 acc = _mm256_add_ps(zero, _mm256_mul_ps(_mm256_i32gather_ps(g, idx[0], 4), w[0]));
    for (int k = 1; k < 8; k++)
        acc = _mm256_add_ps(acc, _mm256_mul_ps(_mm256_mask_i32gather_ps(zero, g, idx[k], _mm256_castsi256_ps(m[k]), 4), w[k]));
    return acc;
}

static inline __m256d exp4d(__m256d x) {
    /* exp of doubles in [-150, 100] (clamped; NaN not handled): 2^n e^r with n = round(x / ln 2),
       r = x - n ln 2 (Cody-Waite, |r| <= 0.35), e^r by its Taylor series to r^11 (relative error < 1e-13) */
    x = _mm256_min_pd(_mm256_max_pd(x, _mm256_set1_pd(-150.0)), _mm256_set1_pd(100.0));
    __m256d n = _mm256_round_pd(_mm256_mul_pd(x, _mm256_set1_pd(1.4426950408889634)), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m256d r = _mm256_fnmadd_pd(n, _mm256_set1_pd(6.93145751953125e-1), x);
    r = _mm256_fnmadd_pd(n, _mm256_set1_pd(1.42860682030941723212e-6), r);
    static const double c[12] = {1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0, 1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0,
                                 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0};
    __m256d p = _mm256_set1_pd(c[0]);
    for (int k = 1; k < 12; k++) p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(c[k]));
    __m256i e = _mm256_slli_epi64(_mm256_add_epi64(_mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(n)), _mm256_set1_epi64x(1023)), 52);
    return _mm256_mul_pd(p, _mm256_castsi256_pd(e));
}

static inline __m256 expf8(__m256 x) {
    /* expf of 8 floats through exp4d in double precision, rounded once to float: the correctly rounded
       value (glibc's expf is within 0.502 ulp of it: the two differ by an ulp at most, rarely) */
    __m256d lo = exp4d(_mm256_cvtps_pd(_mm256_castps256_ps128(x))), hi = exp4d(_mm256_cvtps_pd(_mm256_extractf128_ps(x, 1)));
    return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm256_cvtpd_ps(lo)), _mm256_cvtpd_ps(hi), 1);
}

/* neus_weights for 8 rays at once, lane-major arrays (sample j of lane l at [8 j + l]) */
static void neus_weights8(const float *s, int64_t S, float inv_s, float *w, float *sig) {
    const __m256 one = _mm256_set1_ps(1.0f), zero = _mm256_setzero_ps(), neg = _mm256_set1_ps(-0.0f);
    const __m256 is = _mm256_set1_ps(inv_s), e5 = _mm256_set1_ps(1e-5f), e7 = _mm256_set1_ps(1e-7f);
    for (int64_t j = 0; j < S; j++) {
        __m256 x = _mm256_xor_ps(_mm256_mul_ps(_mm256_load_ps(s + 8 * j), is), neg);
        _mm256_store_ps(sig + 8 * j, _mm256_div_ps(one, _mm256_add_ps(one, expf8(x))));
    }
    __m256 trans = one, prev = _mm256_load_ps(sig);
    for (int64_t j = 0; j + 1 < S; j++) {
        __m256 nxt = _mm256_load_ps(sig + 8 * (j + 1));
        __m256 alpha = _mm256_div_ps(_mm256_add_ps(_mm256_sub_ps(prev, nxt), e5), _mm256_add_ps(prev, e5));
        __m256 cl = _mm256_blendv_ps(alpha, one, _mm256_cmp_ps(alpha, one, _CMP_GT_OQ));
        alpha = _mm256_blendv_ps(cl, zero, _mm256_cmp_ps(alpha, zero, _CMP_LT_OQ));
        _mm256_store_ps(w + 8 * j, _mm256_mul_ps(alpha, trans));
        trans = _mm256_mul_ps(trans, _mm256_add_ps(_mm256_sub_ps(one, alpha), e7));
        prev = nxt;
    }
}

#define R8_MAX 128
/* neus_render_grid for the 8 rays r0 .. r0 + 7 in AVX2 lanes: the scalar loop's operations lane by lane
   (the searchsorted as a count over the nondecreasing cdf, the merge of the two sorted runs by rank),
   the same values but for expf8's rare ulp against expf (bench rays: depth within 5e-7 of the scalar
   loop). S_max = n_u + n_up n_i <= R8_MAX. */
static void neus_render8(const float *grid, int64_t G, const float *o, const float *d, const float *near, const float *far,
                         int64_t r0, float inv_s, int64_t n_u, int64_t n_i, int64_t n_up, float up_inv_s,
                         const float *lin_u, const float *lin_i, float *depth, float *wsum_out) {
    float t[8 * R8_MAX] __attribute__((aligned(32))), sd[8 * R8_MAX] __attribute__((aligned(32)));
    float w[8 * R8_MAX] __attribute__((aligned(32))), sig[8 * R8_MAX] __attribute__((aligned(32)));
    float cdf[8 * R8_MAX] __attribute__((aligned(32))), tn[8 * R8_MAX] __attribute__((aligned(32)));
    float sn[8 * R8_MAX] __attribute__((aligned(32))), tm[8 * R8_MAX] __attribute__((aligned(32)));
    float sm[8 * R8_MAX] __attribute__((aligned(32)));
    int32_t pos_u[8 * R8_MAX] __attribute__((aligned(32))), pos_i[8 * R8_MAX] __attribute__((aligned(32)));
    const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    const __m256i idx3 = _mm256_mullo_epi32(lane, _mm256_set1_epi32(3));
    const float *ob = o + 3 * r0, *db = d + 3 * r0;
    __m256 ox = _mm256_i32gather_ps(ob, idx3, 4), oy = _mm256_i32gather_ps(ob + 1, idx3, 4), oz = _mm256_i32gather_ps(ob + 2, idx3, 4);
    __m256 dx = _mm256_i32gather_ps(db, idx3, 4), dy = _mm256_i32gather_ps(db + 1, idx3, 4), dz = _mm256_i32gather_ps(db + 2, idx3, 4);
    __m256 a = _mm256_loadu_ps(near + r0), fr = _mm256_loadu_ps(far + r0);
    __m256 span = _mm256_sub_ps(fr, a);
    int64_t S = n_u;
    for (int64_t k = 0; k < n_u; k++) {
        __m256 tk = _mm256_add_ps(a, _mm256_mul_ps(span, _mm256_set1_ps(lin_u[k])));
        _mm256_store_ps(t + 8 * k, tk);
        _mm256_store_ps(sd + 8 * k, grid_border_at8(grid, G, _mm256_add_ps(ox, _mm256_mul_ps(tk, dx)),
                                                    _mm256_add_ps(oy, _mm256_mul_ps(tk, dy)),
                                                    _mm256_add_ps(oz, _mm256_mul_ps(tk, dz))));
    }
    const __m256 e5 = _mm256_set1_ps(1e-5f), one = _mm256_set1_ps(1.0f);
    const __m256i onei = _mm256_set1_epi32(1), zeroi = _mm256_setzero_si256();
    for (int64_t it = 0; it < n_up && n_i > 0; it++) {
        neus_weights8(sd, S, up_inv_s * (float)(1 << it), w, sig);
        __m256 tot = _mm256_setzero_ps();
        for (int64_t j = 0; j + 1 < S; j++) {
            __m256 wj = _mm256_add_ps(_mm256_load_ps(w + 8 * j), e5);
            _mm256_store_ps(w + 8 * j, wj);
            tot = _mm256_add_ps(tot, wj);
        }
        __m256 run = _mm256_setzero_ps();
        _mm256_store_ps(cdf, run);
        for (int64_t j = 0; j + 1 < S; j++) {
            run = _mm256_add_ps(run, _mm256_div_ps(_mm256_load_ps(w + 8 * j), tot));
            _mm256_store_ps(cdf + 8 * (j + 1), run);
        }
        const __m256i Sm1 = _mm256_set1_epi32((int)(S - 1));
        for (int64_t k = 0; k < n_i; k++) {
            __m256 u = _mm256_set1_ps(lin_i[k]);
            __m256i cnt = zeroi;  /* searchsorted(right=True) = the count of cdf <= u (cdf nondecreasing) */
            for (int64_t j = 0; j < S; j++)
                cnt = _mm256_sub_epi32(cnt, _mm256_castps_si256(_mm256_cmp_ps(_mm256_load_ps(cdf + 8 * j), u, _CMP_LE_OQ)));
            __m256i below = _mm256_max_epi32(_mm256_sub_epi32(cnt, onei), zeroi), above = _mm256_min_epi32(cnt, Sm1);
            __m256i ib = _mm256_add_epi32(_mm256_slli_epi32(below, 3), lane), ia = _mm256_add_epi32(_mm256_slli_epi32(above, 3), lane);
            __m256 cb = _mm256_i32gather_ps(cdf, ib, 4), ca = _mm256_i32gather_ps(cdf, ia, 4);
            __m256 tb = _mm256_i32gather_ps(t, ib, 4), ta = _mm256_i32gather_ps(t, ia, 4);
            __m256 diff = _mm256_sub_ps(ca, cb);
            __m256 den = _mm256_blendv_ps(diff, one, _mm256_cmp_ps(diff, e5, _CMP_LT_OQ));
            __m256 tk = _mm256_add_ps(tb, _mm256_mul_ps(_mm256_div_ps(_mm256_sub_ps(u, cb), den), _mm256_sub_ps(ta, tb)));
            _mm256_store_ps(tn + 8 * k, tk);
            _mm256_store_ps(sn + 8 * k, grid_border_at8(grid, G, _mm256_add_ps(ox, _mm256_mul_ps(tk, dx)),
                                                        _mm256_add_ps(oy, _mm256_mul_ps(tk, dy)),
                                                        _mm256_add_ps(oz, _mm256_mul_ps(tk, dz))));
        }
        /* merge by rank: uniform p goes after the importance samples below it, importance q after the
           uniform samples at or below it (the scalar merge takes the uniform sample on ties) */
        for (int64_t p = 0; p < S; p++) _mm256_store_si256((__m256i *)(pos_u + 8 * p), _mm256_set1_epi32((int)p));
        for (int64_t q = 0; q < n_i; q++) {
            __m256 tq = _mm256_load_ps(tn + 8 * q);
            __m256i above_q = zeroi;  /* uniform samples strictly above tn[q] */
            for (int64_t p = 0; p < S; p++) {
                __m256i lt = _mm256_castps_si256(_mm256_cmp_ps(tq, _mm256_load_ps(t + 8 * p), _CMP_LT_OQ));
                __m256i *pu = (__m256i *)(pos_u + 8 * p);
                _mm256_store_si256(pu, _mm256_sub_epi32(_mm256_load_si256(pu), lt));
                above_q = _mm256_sub_epi32(above_q, lt);
            }
            _mm256_store_si256((__m256i *)(pos_i + 8 * q), _mm256_sub_epi32(_mm256_set1_epi32((int)(q + S)), above_q));
        }
        for (int64_t p = 0; p < S; p++) for (int l = 0; l < 8; l++) {
            int32_t at = 8 * pos_u[8 * p + l] + l;
            tm[at] = t[8 * p + l]; sm[at] = sd[8 * p + l];
        }
        for (int64_t q = 0; q < n_i; q++) for (int l = 0; l < 8; l++) {
            int32_t at = 8 * pos_i[8 * q + l] + l;
            tm[at] = tn[8 * q + l]; sm[at] = sn[8 * q + l];
        }
        S += n_i;
        memcpy(t, tm, (size_t)(8 * S) * sizeof(float));
        memcpy(sd, sm, (size_t)(8 * S) * sizeof(float));
    }
    neus_weights8(sd, S, inv_s, w, sig);
    __m256 ws = _mm256_setzero_ps(), dep = _mm256_setzero_ps(), half = _mm256_set1_ps(0.5f);
    for (int64_t j = 0; j + 1 < S; j++) {
        __m256 wj = _mm256_load_ps(w + 8 * j);
        ws = _mm256_add_ps(ws, wj);
        dep = _mm256_add_ps(dep, _mm256_mul_ps(wj, _mm256_mul_ps(half, _mm256_add_ps(_mm256_load_ps(t + 8 * (j + 1)), _mm256_load_ps(t + 8 * j)))));
    }
    __m256 rest = _mm256_max_ps(_mm256_sub_ps(one, ws), _mm256_setzero_ps());
    _mm256_storeu_ps(depth + r0, _mm256_add_ps(dep, _mm256_mul_ps(rest, fr)));
    _mm256_storeu_ps(wsum_out + r0, ws);
}
#endif

/* acevis.core.model.render.render_depth without gradients or jitter, with sdf_fn = the grid_sdf_fn of
   grid (1, 1, G, G, G): depth and weight_sum per ray (rays (N, 3) o + t d from near to far). */
void neus_render_grid(const float *grid, int64_t G, const float *o, const float *d, const float *near, const float *far,
                      int64_t N, float inv_s, int64_t n_u, int64_t n_i, int64_t n_up, float up_inv_s,
                      float *depth, float *wsum_out) {
    int64_t S_max = n_u + n_up * n_i;
    float t[1024], sd[1024], w[1024], cdf[1024], tn[1024], sn[1024], tm[1024], sm[1024];
    if (S_max > 1024) return;
    int64_t r = 0;
#if defined(__AVX2__)
    if (S_max <= R8_MAX && N >= 8) {  /* 8 rays at a time in AVX2 lanes, the rest below */
        float lin_u[R8_MAX], lin_i[R8_MAX];
        for (int64_t k = 0; k < n_u; k++) lin_u[k] = linspace_at(0.0f, 1.0f, n_u, k);
        for (int64_t k = 0; k < n_i; k++) lin_i[k] = linspace_at(0.5f / (float)n_i, 1.0f - 0.5f / (float)n_i, n_i, k);
        for (; r + 8 <= N; r += 8)
            neus_render8(grid, G, o, d, near, far, r, inv_s, n_u, n_i, n_up, up_inv_s, lin_u, lin_i, depth, wsum_out);
    }
#endif
    for (; r < N; r++) {
        const float *oo = o + 3 * r, *dd = d + 3 * r;
        float a = near[r], span = far[r] - near[r];
        int64_t S = n_u;
        for (int64_t k = 0; k < n_u; k++) {
            t[k] = a + span * linspace_at(0.0f, 1.0f, n_u, k);
            sd[k] = grid_border_at(grid, G, oo[0] + t[k] * dd[0], oo[1] + t[k] * dd[1], oo[2] + t[k] * dd[2]);
        }
        for (int64_t it = 0; it < n_up && n_i > 0; it++) {
            neus_weights(sd, S, up_inv_s * (float)(1 << it), w);
            float tot = 0.0f;
            for (int64_t j = 0; j + 1 < S; j++) { w[j] += 1e-5f; tot += w[j]; }
            cdf[0] = 0.0f;
            float run = 0.0f;
            for (int64_t j = 0; j + 1 < S; j++) { run += w[j] / tot; cdf[j + 1] = run; }
            int64_t idx = 0;
            for (int64_t k = 0; k < n_i; k++) {
                float u = linspace_at(0.5f / (float)n_i, 1.0f - 0.5f / (float)n_i, n_i, k);
                while (idx < S && cdf[idx] <= u) idx++;  /* searchsorted(right=True), u increasing */
                int64_t below = idx - 1 < 0 ? 0 : idx - 1, above = idx > S - 1 ? S - 1 : idx;
                float cb = cdf[below], ca = cdf[above], den = ca - cb < 1e-5f ? 1.0f : ca - cb;
                tn[k] = t[below] + (u - cb) / den * (t[above] - t[below]);
                sn[k] = grid_border_at(grid, G, oo[0] + tn[k] * dd[0], oo[1] + tn[k] * dd[1], oo[2] + tn[k] * dd[2]);
            }
            /* merge the two sorted runs (the importance samples are nondecreasing) */
            int64_t p = 0, q = 0, m = 0;
            while (p < S || q < n_i) {
                if (q >= n_i || (p < S && t[p] <= tn[q])) { tm[m] = t[p]; sm[m++] = sd[p++]; }
                else { tm[m] = tn[q]; sm[m++] = sn[q++]; }
            }
            S += n_i;
            memcpy(t, tm, (size_t)S * sizeof(float));
            memcpy(sd, sm, (size_t)S * sizeof(float));
        }
        neus_weights(sd, S, inv_s, w);
        float ws = 0.0f, dep = 0.0f;
        for (int64_t j = 0; j + 1 < S; j++) {
            ws += w[j];
            dep += w[j] * (0.5f * (t[j + 1] + t[j]));
        }
        float rest = 1.0f - ws;
        depth[r] = dep + (rest > 0.0f ? rest : 0.0f) * far[r];
        wsum_out[r] = ws;
    }
}

/* One trilinear sample of the 2-channel grid ch (2, R, R, R) (tsdf * observed, observed) at grid_sample
   coordinates (gx -> k, gy -> j, gz -> i; align_corners=True, zero padding), as ATen's
   grid_sampler_3d_cpu_impl computes it. */
static inline void trilinear2(const float *ch, int64_t R, float gx, float gy, float gz, float *v0, float *v1) {
    float size1 = (float)(R - 1);
    float ix = ((gx + 1.0f) / 2.0f) * size1;
    float iy = ((gy + 1.0f) / 2.0f) * size1;
    float iz = ((gz + 1.0f) / 2.0f) * size1;
    int64_t ix_tnw = (int64_t)floorf(ix), iy_tnw = (int64_t)floorf(iy), iz_tnw = (int64_t)floorf(iz);
    int64_t ix_tne = ix_tnw + 1, iy_tne = iy_tnw, iz_tne = iz_tnw;
    int64_t ix_tsw = ix_tnw, iy_tsw = iy_tnw + 1, iz_tsw = iz_tnw;
    int64_t ix_tse = ix_tnw + 1, iy_tse = iy_tnw + 1, iz_tse = iz_tnw;
    int64_t ix_bnw = ix_tnw, iy_bnw = iy_tnw, iz_bnw = iz_tnw + 1;
    int64_t ix_bne = ix_tnw + 1, iy_bne = iy_tnw, iz_bne = iz_tnw + 1;
    int64_t ix_bsw = ix_tnw, iy_bsw = iy_tnw + 1, iz_bsw = iz_tnw + 1;
    int64_t ix_bse = ix_tnw + 1, iy_bse = iy_tnw + 1, iz_bse = iz_tnw + 1;
    float tnw = ((float)ix_bse - ix) * ((float)iy_bse - iy) * ((float)iz_bse - iz);
    float tne = (ix - (float)ix_bsw) * ((float)iy_bsw - iy) * ((float)iz_bsw - iz);
    float tsw = ((float)ix_bne - ix) * (iy - (float)iy_bne) * ((float)iz_bne - iz);
    float tse = (ix - (float)ix_bnw) * (iy - (float)iy_bnw) * ((float)iz_bnw - iz);
    float bnw = ((float)ix_tse - ix) * ((float)iy_tse - iy) * (iz - (float)iz_tse);
    float bne = (ix - (float)ix_tsw) * ((float)iy_tsw - iy) * (iz - (float)iz_tsw);
    float bsw = ((float)ix_tne - ix) * (iy - (float)iy_tne) * (iz - (float)iz_tne);
    float bse = (ix - (float)ix_tnw) * (iy - (float)iy_tnw) * (iz - (float)iz_tnw);
    const int64_t xs[8] = {ix_tnw, ix_tne, ix_tsw, ix_tse, ix_bnw, ix_bne, ix_bsw, ix_bse};
    const int64_t ys[8] = {iy_tnw, iy_tne, iy_tsw, iy_tse, iy_bnw, iy_bne, iy_bsw, iy_bse};
    const int64_t zs[8] = {iz_tnw, iz_tne, iz_tsw, iz_tse, iz_bnw, iz_bne, iz_bsw, iz_bse};
    const float ws[8] = {tnw, tne, tsw, tse, bnw, bne, bsw, bse};
    const int64_t plane = R * R * R;
    float a = 0.0f, b = 0.0f;
    for (int c = 0; c < 8; c++) {
        if (xs[c] >= 0 && xs[c] < R && ys[c] >= 0 && ys[c] < R && zs[c] >= 0 && zs[c] < R) {
            int64_t q = (zs[c] * R + ys[c]) * R + xs[c];
            a += ch[q] * ws[c];
            b += ch[plane + q] * ws[c];
        }
    }
    *v0 = a;
    *v1 = b;
}

/* Evaluate sample s of a ray: observed flag and value, as acevis.core.raycast.march computes them. */
static inline int sample_at(const float *ch, const float *tsdf, const float *weight, int64_t R, int nearest,
                            const float *ag, const float *bg, float t0, float dt, int64_t s,
                            float *value, float *t_out) {
    float t = fmaf((float)s, dt, t0);  /* torch.addcmul rounds once */
    *t_out = t;
    if (nearest) {
        float f0 = floorf(ag[0] + t * bg[0]), f1 = floorf(ag[1] + t * bg[1]), f2 = floorf(ag[2] + t * bg[2]);
        float hi = (float)(R - 1);
        f0 = f0 < 0.0f ? 0.0f : (f0 > hi ? hi : f0);
        f1 = f1 < 0.0f ? 0.0f : (f1 > hi ? hi : f1);
        f2 = f2 < 0.0f ? 0.0f : (f2 > hi ? hi : f2);
        int64_t q = ((int64_t)f0 * R + (int64_t)f1) * R + (int64_t)f2;
        if (weight[q] > 0.0f) { *value = tsdf[q]; return 1; }
        *value = 1.0f;
        return 0;
    }
    float gx = ag[0] + t * bg[0], gy = ag[1] + t * bg[1], gz = ag[2] + t * bg[2];
    float v0, v1;
    trilinear2(ch, R, gx, gy, gz, &v0, &v1);
    float frac = v1 < 1e-6f ? 1e-6f : v1;
    *value = v0 / frac;
    return v1 >= 0.5f;
}

/* The cell of sample s in the skip field: trilinear -> the (R+1)^3 cells floor(ix) + 1 (a cell is the
   2x2x2 corner block grid_sample reads), nearest -> the R^3 voxels. pos: the sample's continuous
   coordinates in cell units (x, y, z order of ag); returns -1 - cell where a coordinate was clamped. */
static inline int64_t field_cell(int64_t R, int nearest, const float *ag, const float *bg, float t0, float dt,
                                 int64_t s, float *pos) {
    float t = fmaf((float)s, dt, t0);  /* torch.addcmul rounds once */
    int64_t c[3];
    int clamped = 0;
    float size1 = (float)(R - 1);
    int64_t top = nearest ? R - 1 : R;
    for (int a = 0; a < 3; a++) {
        float x = ag[a] + t * bg[a];
        if (!nearest) x = ((x + 1.0f) / 2.0f) * size1;
        float f = floorf(x);
        pos[a] = x;
        int64_t q = (int64_t)f + (nearest ? 0 : 1);
        if (q < 0) { q = 0; clamped = 1; }
        if (q > top) { q = top; clamped = 1; }
        c[a] = q;
    }
    int64_t n = nearest ? R : R + 1;
    /* trilinear cells are indexed [z][y][x] of grid_sample = [i][j][k] of the volume; nearest voxels
       [x][y][z] of a = the same [i][j][k] */
    int64_t cell = nearest ? (c[0] * n + c[1]) * n + c[2] : (c[2] * n + c[1]) * n + c[0];
    return clamped ? -1 - cell : cell;
}

/* First + to - crossing between consecutive observed samples of each ray (surface = 1), or either
   way (surface = 0), skipping the samples whose cell is farther than its distance field allows from
   any cell that could hold the crossing's second sample. Writes the step after the crossing
   (-1: none) and the interpolated zero crossing's parameter t (0: none). */
void march_first_crossing(const float *ch, const float *tsdf, const float *weight, int64_t R, int nearest,
                          const uint8_t *dist, float step_vox, int surface,
                          const float *ag, const float *bg, const float *t0, const float *dt, const int64_t *count,
                          int64_t n_rays, int64_t *step_out, float *t_out) {
    for (int64_t r = 0; r < n_rays; r++) {
        const float *a_ = ag + 3 * r, *b_ = bg + 3 * r;
        float tr0 = t0[r], dtr = dt[r];
        int64_t n = count[r];
        int64_t s = 0, found = -1;
        float t_hit = 0.0f;
        int have_prev = 0, prev_obs = 0;
        float prev_val = 0.0f, prev_t = 0.0f;
        /* per-step displacement of the sample in cell units, per axis */
        float scale = nearest ? 1.0f : (float)(R - 1) / 2.0f;
        float inv_step[3];
        for (int a = 0; a < 3; a++) {
            float dl = fabsf(dtr * b_[a] * scale);
            inv_step[a] = dl > 1e-12f ? 1.0f / dl : 1e12f;
        }
        while (s < n) {
            float pos[3];
            int d = 0;
            if (dist) {
                int64_t cell = field_cell(R, nearest, a_, b_, tr0, dtr, s, pos);
                if (cell < 0) {
                    /* clamped: a trilinear sample there has no corner inside (not observed); a nearest one
                       reads the border voxel. Either way no skipping beyond this sample. */
                    int up_end = !surface && have_prev && prev_obs && prev_val <= 0.0f;
                if (!up_end && (!nearest || dist[-1 - cell] > 0)) { have_prev = 0; s += 1; continue; }
                } else {
                    d = dist[cell];
                }
            }
            if (d > 0 && !surface && have_prev && prev_obs && prev_val <= 0.0f) {
                /* leaving the seeds: this sample (> 0 or unobserved) may end an upward crossing */
                d = 0;
            }
            if (d > 0) {
                have_prev = 0;
                /* the cells within d - 1 of this one hold no seed: the box [c - d + 1, c + d) per axis.
                   Samples s + 1 .. s + k stay strictly inside it (1e-3 cells of margin for rounding). */
                float x = 1e30f;
                for (int a = 0; a < 3; a++) {
                    float f = pos[a] - floorf(pos[a]);
                    float fwd = (b_[a] * dtr >= 0.0f) ? 1.0f - f : f;
                    float room = fwd + (float)(d - 1) - 1e-3f;
                    float m = room * inv_step[a];
                    if (m < x) x = m;
                }
                int64_t k = x > 0.0f ? (int64_t)ceilf(x) - 1 : 0;
                if (k < 0) k = 0;
                s += k + 1;
                continue;
            }
            if (!have_prev && s > 0) {
                prev_obs = sample_at(ch, tsdf, weight, R, nearest, a_, b_, tr0, dtr, s - 1, &prev_val, &prev_t);
                have_prev = 1;
            }
            float val, t;
            int obs = sample_at(ch, tsdf, weight, R, nearest, a_, b_, tr0, dtr, s, &val, &t);
            if (have_prev && prev_obs && obs) {
                int down = prev_val > 0.0f && val <= 0.0f;
                int up = prev_val <= 0.0f && val > 0.0f;
                if (down || (!surface && up)) {
                    float denom = prev_val - val;
                    float w = fabsf(denom) > 1e-9f ? prev_val / denom : 0.5f;
                    w = w < 0.0f ? 0.0f : (w > 1.0f ? 1.0f : w);
                    t_hit = prev_t + w * (t - prev_t);
                    found = s;
                    break;
                }
            }
            have_prev = 1;
            prev_obs = obs;
            prev_val = val;
            prev_t = t;
            s++;
        }
        step_out[r] = found;
        t_out[r] = found >= 0 ? t_hit : 0.0f;
    }
}
"""


def _arch_flags() -> list[str]:
    """``-mavx2 -mfma`` on an x86 CPU that has both (the kernels' loops vectorise; fmaf becomes one
    instruction), else nothing. Part of the cached library's name, so a CPU without them never loads
    a build that uses them."""
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return []
    try:
        words = set(Path("/proc/cpuinfo").read_text(errors="replace").split())
    except OSError:
        return []
    return ["-mavx2", "-mfma"] if {"avx2", "fma"} <= words else []


def _compiler() -> str | None:
    cc = os.environ.get("CC") or "cc"
    return shutil.which(cc) or shutil.which("gcc") or shutil.which("clang")


def _cache_dir() -> Path:
    env = os.environ.get("ACEVIS_KERNEL_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "acevis" / "kernels"


def _build(cc: str) -> Path:
    flags = CFLAGS + _arch_flags()
    tag = hashlib.sha256((SOURCE + " ".join(flags) + cc + sys.platform).encode()).hexdigest()[:16]
    out_dir = _cache_dir()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        out_dir = Path(tempfile.gettempdir()) / "acevis-kernels"
        out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"acevis_kernels_{tag}.so"
    if lib.exists():
        return lib
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        src = Path(tmp) / "kernels.c"
        src.write_text(SOURCE)
        so = Path(tmp) / "kernels.so"
        subprocess.run([cc, *flags, "-o", str(so), str(src), "-lm"], check=True, capture_output=True, timeout=120)
        os.replace(so, lib)  # atomic: concurrent workers each build and the last one wins
    return lib


@functools.cache
def _load() -> ctypes.CDLL | None:
    cc = _compiler()
    if cc is None:
        logging.getLogger("acevis").info("no C compiler: the TSDF kernels run in torch")
        return None
    try:
        lib = ctypes.CDLL(str(_build(cc)))
    except (OSError, subprocess.SubprocessError) as e:
        logging.getLogger("acevis").warning("C kernels unavailable (%s): the TSDF kernels run in torch", e)
        return None
    p, i64, f32, u8 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float, ctypes.c_uint8
    del u8
    lib.chessboard_distance.argtypes = [p, p, p, i64, i64, i64]
    lib.chessboard_distance.restype = None
    lib.skip_seeds.argtypes = [p, p, i64, ctypes.c_int, p]
    lib.skip_seeds.restype = None
    lib.tsdf_integrate.argtypes = [p, i64, i64, i64, p, p, i64, f32, f32, f32, f32, f32, f32, p, p, p, p, p, p]
    lib.tsdf_integrate.restype = None
    lib.depth_stats.argtypes = [p, i64, i64, i64, f32, f32, p, p]
    lib.depth_stats.restype = None
    lib.grid_sample_border.argtypes = [p, i64, i64, p, i64, p]
    lib.grid_sample_border.restype = None
    lib.triplane_sample.argtypes = [p, i64, i64, i64, p, i64, i64, p]
    lib.triplane_sample.restype = None
    lib.grasp_features.argtypes = [p, i64, i64, p, p, i64, i64, f32, f32, f32, p, i64]
    lib.grasp_features.restype = None
    lib.triplane_rows.argtypes = [p, i64, i64, p, i64, p, i64]
    lib.triplane_rows.restype = None
    lib.neus_render_grid.argtypes = [p, i64, p, p, p, p, i64, f32, i64, i64, i64, f32, p, p]
    lib.neus_render_grid.restype = None
    lib.march_first_crossing.argtypes = [p, p, p, i64, ctypes.c_int, p, f32, ctypes.c_int, p, p, p, p, p, i64, p, p]
    lib.march_first_crossing.restype = None
    return lib


def kernels() -> ctypes.CDLL | None:
    """The compiled kernels, or None (no compiler, or ``ACEVIS_CKERNEL=0``): use the torch code."""
    if os.environ.get(ENV_SWITCH, "1").strip() in ("0", "false", "no", "off"):
        return None
    return _load()
