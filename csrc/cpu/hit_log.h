// The forward's hit log: every blended (Gaussian, pixel) pair with exp(-sigma) and T_i, kept so that
// the backward reads the transmittances instead of replaying the blend (the replay was a third of
// a small render's backward). Torch-free.
//
// Layout (entry e = position e of flat_ids, i.e. one Gaussian of one tile's list):
//   entry_start int64 [M + 1]  hits of entry e are [entry_start[e], entry_start[e + 1]), in the
//                              order the forward blended them (by lane vector, then row)
//   pixel       int16 [H]      tile-local pixel ly * TS + lx (TS <= 32, so < 1024)
//   gauss, trans T [H]         exp(-sigma) and the transmittance in front of the Gaussian
// An entry after its tile went opaque has no hits. 10 bytes per hit for float.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "cpu/hit_arrays.h"
#include "cpu/raster_args.h"

namespace geal_splat {
namespace cpu {

template <typename T>
struct HitLogView {
  const int64_t* entry_start = nullptr;  // [M + 1]
  const int16_t* pixel = nullptr;        // [H]
  const T* gauss = nullptr;              // [H]
  const T* trans = nullptr;              // [H]
  // H, when the caller gives it: a reader may then load whole vectors that run past a group's end
  // (but not past the log's), masking the lanes it does not own. 0: it reads no further than it owns.
  int64_t size = 0;
};

// Whether a log's entry starts fit the tile lists of `a` (a direct call of the backward op may pass
// anything): M + 1 values, non-decreasing from 0 to H. O(M). Its pixels are checked where the
// backward reads them (a pixel outside its tile's part of the image makes rasterize_backward
// return false and is not used).
template <typename T>
bool hit_log_starts_are_valid(const RasterArgs<T>& a, const HitLogView<T>& log, int64_t n_starts, int64_t H) {
  if (n_starts != a.M + 1 || log.entry_start[0] != 0 || log.entry_start[a.M] != H) return false;
  for (int64_t e = 0; e < a.M; ++e)
    if (log.entry_start[e + 1] < log.entry_start[e]) return false;
  return true;
}

// Hits per thread that a log is meant for. Big batches replay instead: their log would cost the
// forward, in fresh memory, about as much as it saves the backward.
constexpr int64_t kHitLogHitsPerThread = int64_t(1) << 21;

// The max_hits of a forward's log on `threads` threads.
inline int64_t hit_log_budget(int64_t threads) { return kHitLogHitsPerThread * threads; }

// Whether a forward of M intersections should log at all: a batch whose log would overflow anyway
// (most intersections blend several pixels) replays at once instead of logging its first part for
// nothing.
inline bool hit_log_worth_keeping(int64_t M, int64_t budget) { return M <= budget / 4; }

// Collects the hits of a forward's parallel chunks (each chunk, a range of (image, tile) items run
// by one thread, appends to its own storage and writes chunk-relative entry starts), then
// concatenates them in item order into the caller's arrays. Keeping stops, and the log is dropped,
// once it would exceed max_hits: the backward then replays instead (a scene of many faint layers
// can blend far more pairs than it has pixels).
template <typename T>
class HitLogBuilder {
 public:
  struct Chunk {
    int64_t item_begin = 0, entry_begin = 0, size = 0;
    std::unique_ptr<HitStorage<T>> hits;  // taken from the pool, given back by ~HitLogBuilder
  };

  HitLogBuilder(const RasterArgs<T>& a, int64_t* entry_start, int64_t max_hits)
      : a_(a), entry_start_(entry_start), max_hits_(max_hits) {}
  ~HitLogBuilder() {
    for (auto& c : chunks_) give_back(std::move(c->hits));
  }
  HitLogBuilder(const HitLogBuilder&) = delete;
  HitLogBuilder& operator=(const HitLogBuilder&) = delete;

  // A new chunk for items from item_begin on; thread-safe. Null once the log has overflowed.
  Chunk* open(int64_t item_begin) {
    if (overflowed()) return nullptr;
    auto c = std::make_unique<Chunk>();
    c->item_begin = item_begin;
    c->entry_begin = a_.tile_offsets[item_begin];
    std::lock_guard<std::mutex> lock(mutex_);
    c->hits = take();
    chunks_.push_back(std::move(c));
    return chunks_.back().get();
  }
  // Called after each item: counts the item's hits; returns false (stop logging) on overflow.
  bool add(int64_t hits) {
    if (total_.fetch_add(hits) + hits > max_hits_) overflow_ = true;
    return !overflowed();
  }
  int64_t* entry_start() const { return entry_start_; }
  bool overflowed() const { return overflow_.load(); }
  int64_t total() const { return total_.load(); }

  // Writes the hits (total() of them) in item order and makes entry_start absolute. Only when the
  // log has not overflowed.
  template <typename ParallelFor>
  void write(int16_t* pixel, T* gauss, T* trans, ParallelFor&& pf) {
    std::sort(chunks_.begin(), chunks_.end(), [](const auto& l, const auto& r) { return l->item_begin < r->item_begin; });
    const int64_t n = int64_t(chunks_.size());
    std::vector<int64_t> base(n + 1, 0);
    for (int64_t c = 0; c < n; ++c) base[c + 1] = base[c] + chunks_[c]->size;
    // Inline below kSerialHits (a copy of ~10 bytes a hit, a fraction of a millisecond): one
    // chunk per forward chunk otherwise. Every chunk writes its own ranges: no bit depends on it.
    constexpr int64_t kSerialHits = int64_t(1) << 18;
    pf(n, base[n] < kSerialHits ? std::max<int64_t>(n, 1) : 1, [&](int64_t begin, int64_t end) {
      for (int64_t c = begin; c < end; ++c) {
        Chunk& ch = *chunks_[c];
        const int64_t entry_end = c + 1 < n ? chunks_[c + 1]->entry_begin : a_.M;
        for (int64_t e = ch.entry_begin; e < entry_end; ++e) entry_start_[e] += base[c];
        if (ch.size == 0) continue;
        const auto* p = ch.hits->p.get();
        int16_t* dst = pixel + base[c];
        for (int64_t h = 0; h < ch.size; ++h) dst[h] = int16_t(p[h]);
        std::copy(ch.hits->gauss.get(), ch.hits->gauss.get() + ch.size, gauss + base[c]);
        std::copy(ch.hits->trans.get(), ch.hits->trans.get() + ch.size, trans + base[c]);
      }
    });
    entry_start_[a_.M] = base[n];
  }

 private:
  // Storage kept between calls: growing a fresh buffer call after call costs page faults and copies
  // worth the whole blend of a small render. A process-wide pool (not thread_local: a worker thread
  // may end before the builder that borrowed its storage), at most kPoolSize buffers of at most
  // 2 x kHitLogHitsPerThread hits each (48 MB for float; the doubling growth may overshoot the budget).
  static constexpr size_t kPoolSize = 16;
  struct Pool {
    std::mutex mutex;
    std::vector<std::unique_ptr<HitStorage<T>>> free;
  };
  static Pool& pool() {
    static Pool p;
    return p;
  }
  static std::unique_ptr<HitStorage<T>> take() {
    Pool& p = pool();
    std::lock_guard<std::mutex> lock(p.mutex);
    if (p.free.empty()) return std::make_unique<HitStorage<T>>();
    auto s = std::move(p.free.back());
    p.free.pop_back();
    return s;
  }
  static void give_back(std::unique_ptr<HitStorage<T>> s) {
    if (!s || s->capacity > 2 * kHitLogHitsPerThread) return;
    Pool& p = pool();
    std::lock_guard<std::mutex> lock(p.mutex);
    if (p.free.size() < kPoolSize) p.free.push_back(std::move(s));
  }

  const RasterArgs<T>& a_;
  int64_t* entry_start_;
  const int64_t max_hits_;
  std::mutex mutex_;
  std::vector<std::unique_ptr<Chunk>> chunks_;
  std::atomic<int64_t> total_{0};
  std::atomic<bool> overflow_{false};
};

}  // namespace cpu
}  // namespace geal_splat
