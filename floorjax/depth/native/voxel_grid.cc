// Native CPU kernel of floorjax.depth.voxel.voxel_down_sample (method="hash"), an XLA FFI handler.
//
// It reproduces the pure-XLA hash path (see floorjax/depth/voxel.py): the same usable mask (valid, finite,
// leaf finite and > 0), the same float32 bounds, the same grid index expression (Open3D: float64
// floor((p - (min_bound - leaf / 2)) / leaf) clipped to [0, 2^30]; PCL: float32 floor(p * (1 / leaf)) clipped to
// [-2^30, 2^30]), rows in order of each voxel's first point, voxels of row >= capacity dropped, float32 sums of
// [offset from the voxel's float32 corner, colour, 1] accumulated in point order (XLA:CPU's scatter-add order), and
// centroid = corner + sum * (1 / max(count, 1)), and the XLA path's ``packed`` flag. One pass for the bounds, one
// pass that groups (a linear-probing hash table keyed by the packed int32 key, which starts in L2 and doubles at
// half load, or by the three indices when the occupied box is too large for the key) and accumulates, one pass over
// the rows. Single-threaded. Compiled with -ffp-contract=off (no fused multiply-adds in this file); XLA:CPU fuses
// some lanes of its corner expression, so centroids can differ from the XLA path's by 1 float32 ulp (everything
// else is identical).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr float kKeyLimit = 2147481600.0f;  // 2^31 - 2^11, voxel.py's _KEY_LIMIT

inline int32_t wrap_add(int32_t a, int32_t b) {  // int32 arithmetic that wraps like XLA's
  return static_cast<int32_t>(static_cast<uint32_t>(a) + static_cast<uint32_t>(b));
}
inline int32_t wrap_sub(int32_t a, int32_t b) {
  return static_cast<int32_t>(static_cast<uint32_t>(a) - static_cast<uint32_t>(b));
}
inline int32_t wrap_mul(int32_t a, int32_t b) {
  return static_cast<int32_t>(static_cast<uint32_t>(a) * static_cast<uint32_t>(b));
}

struct Index {
  bool open3d;
  double vmin[3];  // Open3D: min_bound - leaf / 2 (float64)
  double leaf64;
  float inv32;  // PCL: 1 / leaf (float32)

  // clip(floor(q), lo, hi) computed as floor(clip(q, lo, hi)) (the same for non-NaN q; q is never NaN for a finite
  // point and a finite leaf), the floor by truncation (no libm call: the baseline x86-64 has no rounding instruction)
  inline int32_t operator()(float p, int a) const {
    if (open3d) {
      double q = (static_cast<double>(p) - vmin[a]) / leaf64;
      q = std::min(std::max(q, 0.0), 1073741824.0);
      return static_cast<int32_t>(q);  // q >= 0: truncation is the floor
    }
    float q = p * inv32;
    q = std::min(std::max(q, -1073741824.0f), 1073741824.0f);
    int32_t t = static_cast<int32_t>(q);
    return static_cast<float>(t) > q ? t - 1 : t;  // |q| <= 2^30: t and float(t) are exact
  }
};

struct PackedBucket {
  int32_t key;  // -1: empty (keys are >= 0)
  int32_t row;
};

struct IndexBucket {
  int32_t ix, iy, iz;
  int32_t row;  // -1: empty
};

inline uint32_t mix(uint32_t h, int bits) { return (h * 0x9E3779B1u) >> (32 - bits); }

// scratch buffers kept per thread across calls (no fresh pages to fault in on every call); reached once per call
// (each thread_local access from a shared library is a __tls_get_addr call)
struct Scratch {
  std::vector<float> cf;
  std::vector<int32_t> row_key, row_points, min_key;
  std::vector<PackedBucket> packed_table;
  std::vector<IndexBucket> index_table;
};

Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

ffi::Error VoxelGridImpl(ffi::Buffer<ffi::F32> xyz, ffi::Buffer<ffi::PRED> valid, ffi::Buffer<ffi::F32> rgb,
                         ffi::Buffer<ffi::F32> leaf, ffi::Buffer<ffi::F32> leaf_lo, int32_t convention,
                         ffi::ResultBuffer<ffi::F32> centroid_out, ffi::ResultBuffer<ffi::PRED> valid_out,
                         ffi::ResultBuffer<ffi::F32> rgb_out, ffi::ResultBuffer<ffi::S32> counts_out,
                         ffi::ResultBuffer<ffi::S32> index_out, ffi::ResultBuffer<ffi::S32> point_voxel_out,
                         ffi::ResultBuffer<ffi::S32> num_out, ffi::ResultBuffer<ffi::PRED> overflow_out,
                         ffi::ResultBuffer<ffi::PRED> packed_out) {
  const int64_t n = static_cast<int64_t>(valid.element_count());
  const int64_t cap = static_cast<int64_t>(counts_out->element_count());
  if (static_cast<int64_t>(xyz.element_count()) != 3 * n) {
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "floorjax_voxel_grid: xyz must be (n, 3)");
  }
  const bool has_rgb = n > 0 && static_cast<int64_t>(rgb.element_count()) == 3 * n &&
                       static_cast<int64_t>(rgb_out->element_count()) == 3 * cap;
  const float* p = xyz.typed_data();
  const bool* v = valid.typed_data();
  const float* col = rgb.typed_data();
  float* cen = centroid_out->typed_data();
  bool* vout = valid_out->typed_data();
  float* rout = rgb_out->typed_data();
  int32_t* cnt = counts_out->typed_data();
  int32_t* vidx = index_out->typed_data();
  int32_t* pv = point_voxel_out->typed_data();

  const float leaf_hi = leaf.typed_data()[0];
  const bool leaf_ok = std::isfinite(leaf_hi) && leaf_hi > 0.0f;
  const float leaf32 = leaf_ok ? leaf_hi : 1.0f;

  // pass 1: usable mask (kept in point_voxel: 0 usable, -1 not) and the float32 bounds of the usable points
  float mn[3] = {std::numeric_limits<float>::infinity(), std::numeric_limits<float>::infinity(),
                 std::numeric_limits<float>::infinity()};
  float mx[3] = {-mn[0], -mn[0], -mn[0]};
  bool any_ok = false;
  for (int64_t i = 0; i < n; ++i) {
    const float x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2];
    const bool ok = leaf_ok && v[i] && std::isfinite(x) && std::isfinite(y) && std::isfinite(z);
    pv[i] = ok ? 0 : -1;
    if (ok) {
      any_ok = true;
      mn[0] = x < mn[0] ? x : mn[0];
      mn[1] = y < mn[1] ? y : mn[1];
      mn[2] = z < mn[2] ? z : mn[2];
      mx[0] = x > mx[0] ? x : mx[0];
      mx[1] = y > mx[1] ? y : mx[1];
      mx[2] = z > mx[2] ? z : mx[2];
    }
  }
  if (!any_ok) {
    for (int a = 0; a < 3; ++a) mn[a] = mx[a] = 0.0f;
  }

  Index index;
  index.open3d = convention == 0;
  float origin[3] = {0.0f, 0.0f, 0.0f};
  index.inv32 = 1.0f / leaf32;
  double lf = static_cast<double>(leaf_hi) + static_cast<double>(leaf_lo.typed_data()[0]) +
              static_cast<double>(leaf_lo.typed_data()[1]);
  if (!leaf_ok) lf = 1.0;
  index.leaf64 = lf;
  for (int a = 0; a < 3; ++a) {
    index.vmin[a] = static_cast<double>(mn[a]) - lf * 0.5;
    if (index.open3d) origin[a] = static_cast<float>(index.vmin[a]);
  }
  int32_t lo[3], dims[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = index(mn[a], a);
    dims[a] = std::max(wrap_add(wrap_sub(index(mx[a], a), lo[a]), 1), 1);
  }
  const bool packed = static_cast<float>(dims[0]) * static_cast<float>(dims[1]) * static_cast<float>(dims[2]) <
                      kKeyLimit;

  // pass 2: group and accumulate. ``bits``: log2 of the XLA path's table (>= 1.5 n' buckets, n' = n rounded up to
  // even: the XLA path pads an odd cloud by one row), whose home buckets reproduce its ``packed`` flag below; the
  // index-hash fallback table uses that size too
  const int64_t n_even = n + (n & 1);
  int bits = 4;
  while ((int64_t{1} << bits) < static_cast<int64_t>(1.5 * static_cast<double>(n_even)) + 1) ++bits;
  const int64_t size = int64_t{1} << bits;
  const int64_t mask = size - 1;
  // float32 point counts (XLA sums ones in float32), at most one row per usable point
  Scratch& sc = scratch();
  sc.cf.resize(static_cast<size_t>(std::min<int64_t>(cap, n)));
  float* cf = sc.cf.data();
  int64_t total = 0;
  sc.row_key.resize(static_cast<size_t>(n));  // every voxel's packed key and point count
  sc.row_points.resize(static_cast<size_t>(n));
  int32_t* row_key = sc.row_key.data();
  int32_t* row_points = sc.row_points.data();

  auto add = [&](int64_t i, int64_t row, const int32_t* id) {
    ++row_points[row];
    if (row >= cap) {
      pv[i] = -1;
      return;
    }
    pv[i] = static_cast<int32_t>(row);
    float* s = cen + 3 * row;
    for (int a = 0; a < 3; ++a) {
      const float corner = origin[a] + static_cast<float>(id[a]) * leaf32;
      s[a] += p[3 * i + a] - corner;
    }
    if (has_rgb) {
      float* r = rout + 3 * row;
      r[0] += col[3 * i];
      r[1] += col[3 * i + 1];
      r[2] += col[3 * i + 2];
    }
    cf[row] += 1.0f;
  };
  auto open_row = [&](const int32_t* id) {
    const int64_t row = total++;
    row_points[row] = 0;
    if (row < cap) {  // a new output row: its index, zero sums
      vidx[3 * row] = id[0];
      vidx[3 * row + 1] = id[1];
      vidx[3 * row + 2] = id[2];
      cen[3 * row] = cen[3 * row + 1] = cen[3 * row + 2] = 0.0f;
      if (has_rgb) rout[3 * row] = rout[3 * row + 1] = rout[3 * row + 2] = 0.0f;
      cf[row] = 0.0f;
    }
    return row;
  };

  if (packed) {
    // a table that starts small (256 KiB: in L2) and doubles at half load, so the probes of a cloud's few tens of
    // thousands of voxels stay in cache (a table sized for n points would miss on nearly every new voxel)
    int tbits = std::min(bits, 15);
    int64_t tmask = (int64_t{1} << tbits) - 1;
    sc.packed_table.assign(tmask + 1, PackedBucket{-1, -1});
    PackedBucket* table = sc.packed_table.data();
    int32_t last_key = -1;  // neighbouring points (pixels) often share a voxel: skip the probe
    int64_t last_row = 0;
    // the sums of the current run of points of one voxel are kept in registers (same additions in the same order)
    int64_t cur = -1;
    bool cur_out = false;  // cur < cap
    float s0 = 0, s1 = 0, s2 = 0, r0 = 0, r1 = 0, r2 = 0, cc = 0, k0 = 0, k1 = 0, k2 = 0;
    auto flush = [&]() {
      if (!cur_out) return;
      cen[3 * cur] = s0;
      cen[3 * cur + 1] = s1;
      cen[3 * cur + 2] = s2;
      if (has_rgb) {
        rout[3 * cur] = r0;
        rout[3 * cur + 1] = r1;
        rout[3 * cur + 2] = r2;
      }
      cf[cur] = cc;
    };
    for (int64_t i = 0; i < n; ++i) {
      if (pv[i] < 0) continue;
      int32_t id[3];
      for (int a = 0; a < 3; ++a) id[a] = index(p[3 * i + a], a);
      const int32_t key = wrap_add(wrap_mul(wrap_add(wrap_mul(wrap_sub(id[0], lo[0]), dims[1]), wrap_sub(id[1], lo[1])),
                                            dims[2]),
                                   wrap_sub(id[2], lo[2]));
      int64_t row = last_row;
      if (key != last_key) {
        int64_t b = mix(static_cast<uint32_t>(key), tbits);
        while (true) {
          PackedBucket& e = table[b];
          if (e.key == key) {
            row = e.row;
            break;
          }
          if (e.key < 0) {
            row = open_row(id);
            row_key[row] = key;
            e.key = key;
            e.row = static_cast<int32_t>(row);
            if (2 * total > tmask + 1) {  // grow: rehash every voxel so far
              ++tbits;
              tmask = (int64_t{1} << tbits) - 1;
              sc.packed_table.assign(tmask + 1, PackedBucket{-1, -1});
              table = sc.packed_table.data();
              for (int64_t r = 0; r < total; ++r) {
                int64_t h = mix(static_cast<uint32_t>(row_key[r]), tbits);
                while (table[h].key >= 0) h = (h + 1) & tmask;
                table[h] = PackedBucket{row_key[r], static_cast<int32_t>(r)};
              }
            }
            break;
          }
          b = (b + 1) & tmask;
        }
        last_key = key;
        last_row = row;
      }
      ++row_points[row];
      if (row != cur) {
        flush();
        cur = row;
        cur_out = row < cap;
        if (cur_out) {
          s0 = cen[3 * row];
          s1 = cen[3 * row + 1];
          s2 = cen[3 * row + 2];
          if (has_rgb) {
            r0 = rout[3 * row];
            r1 = rout[3 * row + 1];
            r2 = rout[3 * row + 2];
          }
          cc = cf[row];
          k0 = origin[0] + static_cast<float>(id[0]) * leaf32;  // the voxel's float32 corner
          k1 = origin[1] + static_cast<float>(id[1]) * leaf32;
          k2 = origin[2] + static_cast<float>(id[2]) * leaf32;
        }
      }
      if (!cur_out) {
        pv[i] = -1;
        continue;
      }
      pv[i] = static_cast<int32_t>(row);
      s0 += p[3 * i] - k0;
      s1 += p[3 * i + 1] - k1;
      s2 += p[3 * i + 2] - k2;
      if (has_rgb) {
        r0 += col[3 * i];
        r1 += col[3 * i + 1];
        r2 += col[3 * i + 2];
      }
      cc += 1.0f;
    }
    flush();
  } else {
    sc.index_table.assign(size, IndexBucket{0, 0, 0, -1});
    IndexBucket* table = sc.index_table.data();
    for (int64_t i = 0; i < n; ++i) {
      if (pv[i] < 0) continue;
      int32_t id[3];
      for (int a = 0; a < 3; ++a) id[a] = index(p[3 * i + a], a);
      const uint32_t h = (static_cast<uint32_t>(id[0]) * 73856093u) ^ (static_cast<uint32_t>(id[1]) * 19349663u) ^
                         (static_cast<uint32_t>(id[2]) * 83492791u);
      int64_t b = mix(h, bits);
      int64_t row;
      while (true) {
        IndexBucket& e = table[b];
        if (e.row >= 0 && e.ix == id[0] && e.iy == id[1] && e.iz == id[2]) {
          row = e.row;
          break;
        }
        if (e.row < 0) {
          row = open_row(id);
          e = IndexBucket{id[0], id[1], id[2], static_cast<int32_t>(row)};
          break;
        }
        b = (b + 1) & mask;
      }
      add(i, row, id);
    }
  }

  // the XLA path's ``packed``: its first hash round (every point scatter-mins (key, point) into its home bucket; the
  // smallest key there wins) must leave at most max(64, n' / 16) points unresolved, and n' < 2^27; here per voxel
  bool xla_packed = packed && n_even < (int64_t{1} << 27);
  if (xla_packed && total > 0) {
    if (static_cast<int64_t>(sc.min_key.size()) < size) {  // INT32_MAX everywhere between calls
      sc.min_key.assign(size, std::numeric_limits<int32_t>::max());
    }
    int32_t* min_key = sc.min_key.data();
    for (int64_t r = 0; r < total; ++r) {
      int32_t& m = min_key[mix(static_cast<uint32_t>(row_key[r]), bits)];
      m = std::min(m, row_key[r]);
    }
    int64_t left = 0;
    for (int64_t r = 0; r < total; ++r) {
      if (min_key[mix(static_cast<uint32_t>(row_key[r]), bits)] != row_key[r]) left += row_points[r];
    }
    for (int64_t r = 0; r < total; ++r) min_key[mix(static_cast<uint32_t>(row_key[r]), bits)] =
        std::numeric_limits<int32_t>::max();
    xla_packed = left <= std::max<int64_t>(64, n_even / 16);
  }

  // pass 3: per row, centroid = corner + sum * (1 / max(count, 1)), colours sum * (1 / max(count, 1))
  const int64_t kept = std::min(total, cap);
  for (int64_t r = 0; r < kept; ++r) {
    const float c = cf[r];
    const float inv = 1.0f / std::max(c, 1.0f);
    cnt[r] = static_cast<int32_t>(c);
    vout[r] = c > 0.0f;
    for (int a = 0; a < 3; ++a) {
      const float corner = origin[a] + static_cast<float>(vidx[3 * r + a]) * leaf32;
      cen[3 * r + a] = corner + cen[3 * r + a] * inv;
    }
    if (has_rgb) {
      for (int a = 0; a < 3; ++a) rout[3 * r + a] *= inv;
    }
  }
  // rows without a voxel: zeros (each output row is written once)
  std::memset(cen + 3 * kept, 0, sizeof(float) * 3 * (cap - kept));
  std::memset(vout + kept, 0, sizeof(bool) * (cap - kept));
  std::memset(cnt + kept, 0, sizeof(int32_t) * (cap - kept));
  std::memset(vidx + 3 * kept, 0, sizeof(int32_t) * 3 * (cap - kept));
  if (has_rgb) std::memset(rout + 3 * kept, 0, sizeof(float) * 3 * (cap - kept));
  num_out->typed_data()[0] = static_cast<int32_t>(kept);
  overflow_out->typed_data()[0] = total > cap;
  packed_out->typed_data()[0] = xla_packed;
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(FloorjaxVoxelGrid, VoxelGridImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()   // xyz (n, 3)
                                  .Arg<ffi::Buffer<ffi::PRED>>()  // valid (n,)
                                  .Arg<ffi::Buffer<ffi::F32>>()   // rgb (n, 3) or (0, 3)
                                  .Arg<ffi::Buffer<ffi::F32>>()   // leaf ()
                                  .Arg<ffi::Buffer<ffi::F32>>()   // leaf_lo (2,)
                                  .Attr<int32_t>("convention")    // 0 open3d, 1 pcl
                                  .Ret<ffi::Buffer<ffi::F32>>()   // centroid (c, 3)
                                  .Ret<ffi::Buffer<ffi::PRED>>()  // valid (c,)
                                  .Ret<ffi::Buffer<ffi::F32>>()   // rgb (c, 3) or (0, 3)
                                  .Ret<ffi::Buffer<ffi::S32>>()   // counts (c,)
                                  .Ret<ffi::Buffer<ffi::S32>>()   // voxel_index (c, 3)
                                  .Ret<ffi::Buffer<ffi::S32>>()   // point_voxel (n,)
                                  .Ret<ffi::Buffer<ffi::S32>>()   // num_voxels ()
                                  .Ret<ffi::Buffer<ffi::PRED>>()  // overflow ()
                                  .Ret<ffi::Buffer<ffi::PRED>>()  // packed ()
);
