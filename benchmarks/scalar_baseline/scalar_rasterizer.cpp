// A plain scalar rasterizer of SPEC §2's compositing rules: the yardstick the ISA paths of
// geal_splat are measured against (benchmarks/bench_isa_floors.py). One thread, no tiles, no
// explicit SIMD (compiled with -O3 -march=native, so the compiler may use the machine's vector unit
// where it can on its own): per image, the Gaussians are sorted by depth (ties by index) and
// appended to the list of every pixel their alpha >= 1/255 ellipse box covers, so each pixel has a
// depth-sorted list; each pixel then composites its list front to back. The backward replays each
// pixel's list front to back for its T_i and walks it back to front with the suffix sum in double.
// It is handed the projected 2D Gaussians (its projection costs nothing).
//
// C interface for ctypes; arrays are contiguous row-major:
//   means2d [I, N, 2], conics [I, N, 3], opacities [Jo, N], colors [Jc, N, D] (D may be 0),
//   depths [I, N]; depth_mode 0: no depth channel, 1: sum z_i w_i, 2: expected depth (divided by
//   max(alpha, 1e-10)). Renders out [I, H, W, D + (depth_mode > 0)], alpha [I, H, W]. Background 0.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

namespace {

constexpr double kAlphaMax = 0.99, kAlphaMin = 1.0 / 255.0, kTransMin = 1e-4, kMinAlpha = 1e-10;

struct Scene {
  int64_t I, N, D, Jc, Jo, H, W;
  int depth_mode;
  const float *means2d, *conics, *opacities, *colors, *depths;
  int64_t channels() const { return D + (depth_mode > 0 ? 1 : 0); }
};

// The per-pixel lists of one image (CSR: list of pixel p is ids[start[p] .. start[p + 1])).
struct PixelLists {
  std::vector<int64_t> start;
  std::vector<int32_t> ids;
};

// Pixel centres within the conservative box of the alpha >= 1/255 region of Gaussian n.
bool pixel_box(const Scene& s, int64_t image, int64_t n, int64_t& x0, int64_t& x1, int64_t& y0, int64_t& y1) {
  const float o = s.opacities[(image / (s.I / s.Jo)) * s.N + n];
  if (!(o >= kAlphaMin)) return false;
  const float* q = s.conics + (image * s.N + n) * 3;
  const double a = q[0], b = q[1], c = q[2], det = a * c - b * b;
  if (!(a > 0 && det > 0)) return false;
  const double L = std::log(255.0 * o);  // alpha >= 1/255 needs sigma <= L
  const double rx = std::sqrt(2.0 * L * c / det), ry = std::sqrt(2.0 * L * a / det);
  const float* m = s.means2d + (image * s.N + n) * 2;
  x0 = std::max<int64_t>(0, int64_t(std::ceil(m[0] - rx - 0.5)));
  x1 = std::min<int64_t>(s.W - 1, int64_t(std::floor(m[0] + rx - 0.5)));
  y0 = std::max<int64_t>(0, int64_t(std::ceil(m[1] - ry - 0.5)));
  y1 = std::min<int64_t>(s.H - 1, int64_t(std::floor(m[1] + ry - 0.5)));
  return x0 <= x1 && y0 <= y1;
}

void build_lists(const Scene& s, int64_t image, PixelLists& pl) {
  std::vector<int32_t> order(s.N);
  std::iota(order.begin(), order.end(), 0);
  const float* z = s.depths + image * s.N;
  std::stable_sort(order.begin(), order.end(), [&](int32_t l, int32_t r) { return z[l] < z[r]; });
  const int64_t P = s.H * s.W;
  pl.start.assign(P + 1, 0);
  int64_t x0, x1, y0, y1;
  for (int32_t n : order)
    if (pixel_box(s, image, n, x0, x1, y0, y1))
      for (int64_t y = y0; y <= y1; ++y)
        for (int64_t x = x0; x <= x1; ++x) ++pl.start[y * s.W + x + 1];
  for (int64_t p = 0; p < P; ++p) pl.start[p + 1] += pl.start[p];
  pl.ids.resize(pl.start[P]);
  std::vector<int64_t> fill(pl.start.begin(), pl.start.end() - 1);
  for (int32_t n : order)
    if (pixel_box(s, image, n, x0, x1, y0, y1))
      for (int64_t y = y0; y <= y1; ++y)
        for (int64_t x = x0; x <= x1; ++x) pl.ids[fill[y * s.W + x]++] = n;
}

// exp(-sigma) and the clamped alpha of Gaussian n at pixel centre (px, py); false where skipped.
inline bool hit(const Scene& s, int64_t image, int64_t n, float px, float py, float& g, float& raw, float& alpha,
                float& dx, float& dy) {
  const float* m = s.means2d + (image * s.N + n) * 2;
  const float* q = s.conics + (image * s.N + n) * 3;
  dx = m[0] - px;
  dy = m[1] - py;
  const float sigma = 0.5f * (q[0] * dx * dx + q[2] * dy * dy) + q[1] * dx * dy;
  g = std::exp(-sigma);
  raw = s.opacities[(image / (s.I / s.Jo)) * s.N + n] * g;
  alpha = std::min(float(kAlphaMax), raw);
  return alpha >= float(kAlphaMin);
}

}  // namespace

struct ScalarContext {
  Scene s;
  std::vector<PixelLists> lists;  // per image, kept for the backward
};

extern "C" {

ScalarContext* scalar_forward(int64_t I, int64_t N, int64_t D, int64_t Jc, int64_t Jo, int64_t H, int64_t W,
                              int depth_mode, const float* means2d, const float* conics, const float* opacities,
                              const float* colors, const float* depths, float* out, float* out_alpha) {
  auto* ctx = new ScalarContext{{I, N, D, Jc, Jo, H, W, depth_mode, means2d, conics, opacities, colors, depths}, {}};
  const Scene& s = ctx->s;
  ctx->lists.resize(I);
  const int64_t C = s.channels();
  std::vector<float> acc(C);
  for (int64_t i = 0; i < I; ++i) {
    PixelLists& pl = ctx->lists[i];
    build_lists(s, i, pl);
    const float* col = D > 0 ? colors + (i / (I / Jc)) * N * D : nullptr;
    const float* z = depths + i * N;
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x) {
        const int64_t p = y * W + x;
        std::fill(acc.begin(), acc.end(), 0.0f);
        float T = 1.0f, g, raw, alpha, dx, dy;
        for (int64_t e = pl.start[p]; e < pl.start[p + 1]; ++e) {
          const int64_t n = pl.ids[e];
          if (!hit(s, i, n, x + 0.5f, y + 0.5f, g, raw, alpha, dx, dy)) continue;
          const float next = T * (1.0f - alpha);
          if (next < float(kTransMin)) break;
          const float w = alpha * T;
          for (int64_t d = 0; d < D; ++d) acc[d] += w * col[n * D + d];
          if (depth_mode > 0) acc[D] += w * z[n];
          T = next;
        }
        float* o = out + ((i * H + y) * W + x) * C;
        for (int64_t d = 0; d < D; ++d) o[d] = acc[d];
        const float a = 1.0f - T;
        if (depth_mode == 1) o[D] = acc[D];
        if (depth_mode == 2) o[D] = acc[D] / std::max(a, float(kMinAlpha));
        out_alpha[(i * H + y) * W + x] = a;
      }
  }
  return ctx;
}

// Gradients (zeroed here): v_means2d [I,N,2], v_conics [I,N,3], v_opacities [Jo,N],
// v_colors [Jc,N,D], v_depths [I,N], for cotangents v_out [I,H,W,C] and v_alpha [I,H,W].
void scalar_backward(const ScalarContext* ctx, const float* v_out, const float* v_alpha, float* v_means2d,
                     float* v_conics, float* v_opacities, float* v_colors, float* v_depths) {
  const Scene& s = ctx->s;
  const int64_t I = s.I, N = s.N, D = s.D, H = s.H, W = s.W, C = s.channels();
  std::fill(v_means2d, v_means2d + I * N * 2, 0.0f);
  std::fill(v_conics, v_conics + I * N * 3, 0.0f);
  std::fill(v_opacities, v_opacities + s.Jo * N, 0.0f);
  if (D > 0) std::fill(v_colors, v_colors + s.Jc * N * D, 0.0f);
  std::fill(v_depths, v_depths + I * N, 0.0f);
  struct Hit {
    int32_t n;
    float g, raw, alpha, T, dx, dy;
  };
  std::vector<Hit> hits;
  for (int64_t i = 0; i < I; ++i) {
    const PixelLists& pl = ctx->lists[i];
    const float* col = D > 0 ? s.colors + (i / (I / s.Jc)) * N * D : nullptr;
    float* vcol = D > 0 ? v_colors + (i / (I / s.Jc)) * N * D : nullptr;
    float* vop = v_opacities + (i / (I / s.Jo)) * N;
    const float* z = s.depths + i * N;
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x) {
        const int64_t p = y * W + x;
        hits.clear();
        float T = 1.0f;
        double dsum = 0;
        for (int64_t e = pl.start[p]; e < pl.start[p + 1]; ++e) {
          Hit h;
          h.n = pl.ids[e];
          if (!hit(s, i, h.n, x + 0.5f, y + 0.5f, h.g, h.raw, h.alpha, h.dx, h.dy)) continue;
          const float next = T * (1.0f - h.alpha);
          if (next < float(kTransMin)) break;
          h.T = T;
          dsum += double(h.alpha * T * z[h.n]);
          hits.push_back(h);
          T = next;
        }
        const float* go = v_out + ((i * H + y) * W + x) * C;
        double g_alpha = v_alpha[(i * H + y) * W + x];
        double g_depth = s.depth_mode > 0 ? go[D] : 0.0;
        if (s.depth_mode == 2) {
          const double a = 1.0 - T, denom = std::max(a, kMinAlpha);
          if (a >= kMinAlpha) g_alpha += -g_depth * dsum / (denom * denom);
          g_depth /= denom;
        }
        double suffix = -double(T) * g_alpha;  // T_final (g . background - g_alpha), background 0
        for (int64_t k = int64_t(hits.size()) - 1; k >= 0; --k) {
          const Hit& h = hits[k];
          const float w = h.alpha * h.T;
          double gw = 0;
          for (int64_t d = 0; d < D; ++d) {
            gw += double(go[d]) * col[h.n * D + d];
            vcol[h.n * D + d] += w * go[d];
          }
          if (s.depth_mode > 0) {
            gw += g_depth * z[h.n];
            v_depths[i * N + h.n] += float(w * g_depth);
          }
          const double v_a = double(h.T) * gw - suffix / (1.0 - h.alpha);
          suffix += gw * w;
          if (h.raw > float(kAlphaMax)) continue;  // clamped: no gradient to o or sigma
          vop[h.n] += float(v_a * h.g);
          const double v_sigma = -v_a * h.raw;
          const float* q = s.conics + (i * N + h.n) * 3;
          v_means2d[(i * N + h.n) * 2 + 0] += float(v_sigma * (q[0] * h.dx + q[1] * h.dy));
          v_means2d[(i * N + h.n) * 2 + 1] += float(v_sigma * (q[1] * h.dx + q[2] * h.dy));
          v_conics[(i * N + h.n) * 3 + 0] += float(v_sigma * 0.5 * h.dx * h.dx);
          v_conics[(i * N + h.n) * 3 + 1] += float(v_sigma * h.dx * h.dy);
          v_conics[(i * N + h.n) * 3 + 2] += float(v_sigma * 0.5 * h.dy * h.dy);
        }
      }
  }
}

void scalar_free(ScalarContext* ctx) { delete ctx; }

}  // extern "C"
