// The frozen backbone's features for training the paper's DepthNet (model.depth_arch = vits-dpt).
// The ViT-S/14 never changes during training, so the features of an image are the same every
// epoch: the cache computes them once per (sequence, camera, frame, flipped) and keeps them in
// memory up to a size limit, then on disk up to a second limit, beyond which they are computed
// again each time they are needed. Every feature is computed the same way whatever the cache
// holds (one image per backbone call, B = 1), so training with the cache gives the same bytes as
// training without it (tests/test_train_vit.cpp checks memory, disk and off).
// A scaled crop (augment.scale_crop > 0) changes the image, so its features cannot be reused:
// the cache refuses such batches; the horizontal flip is a separate entry.
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <unordered_map>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/train/dataset.hpp"
#include "coprou/train/model.hpp"

namespace coprou {
namespace train {

struct FeatureKey {
  int sequence = 0, camera = 2, frame = 0;
  bool flip = false;
  bool operator==(const FeatureKey& o) const {
    return sequence == o.sequence && camera == o.camera && frame == o.frame && flip == o.flip;
  }
  uint64_t packed() const {
    return (uint64_t(uint32_t(sequence)) << 34) ^ (uint64_t(camera & 3) << 32) ^ (uint64_t(uint32_t(frame)) << 1) ^
           uint64_t(flip);
  }
};
struct FeatureKeyHash {
  size_t operator()(const FeatureKey& k) const { return std::hash<uint64_t>()(k.packed()); }
};

struct FeatureCacheOptions {
  size_t memory_bytes = size_t(2048) << 20;  ///< 0: nothing in memory
  size_t disk_bytes = 0;                     ///< 0: nothing on disk
  std::string disk_dir;                      ///< where disk entries go (emptied on construction)
};

template <typename T>
class VitFeatureCache {
 public:
  using Features = std::array<Tensor4<T>, 4>;
  struct Stats {
    int64_t memory_hits = 0, disk_hits = 0, computed = 0;
    size_t memory_bytes = 0, disk_bytes = 0;
  };

  explicit VitFeatureCache(FeatureCacheOptions o) : o_(std::move(o)) {
    if (o_.disk_bytes > 0) {
      check(!o_.disk_dir.empty(), "feature cache: a disk limit needs a folder");
      std::error_code ec;
      std::filesystem::remove_all(o_.disk_dir, ec);
      std::filesystem::create_directories(o_.disk_dir, ec);
      if (ec) fail(o_.disk_dir, ": cannot create the feature cache folder (", ec.message(), ")");
    }
  }
  /// Removes the disk entries (the folder itself too).
  void clear_disk() {
    if (o_.disk_bytes == 0) return;
    std::error_code ec;
    std::filesystem::remove_all(o_.disk_dir, ec);
    disk_.clear();
    stats_.disk_bytes = 0;
  }

  /// The features of `key`: from memory, from disk, or `compute(VitFeatures<T>&)` (then kept
  /// while there is room). Valid until the next call.
  template <typename Compute>
  const Features& get(const FeatureKey& key, Compute&& compute) {
    const auto m = memory_.find(key);
    if (m != memory_.end()) {
      ++stats_.memory_hits;
      return m->second;
    }
    const auto d = disk_.find(key);
    if (d != disk_.end()) {
      ++stats_.disk_hits;
      read_entry(d->second, scratch_.feat);
      return scratch_.feat;
    }
    compute(scratch_);
    ++stats_.computed;
    const size_t bytes = entry_bytes(scratch_.feat);
    if (stats_.memory_bytes + bytes <= o_.memory_bytes) {
      stats_.memory_bytes += bytes;
      return memory_.emplace(key, scratch_.feat).first->second;
    }
    if (stats_.disk_bytes + bytes <= o_.disk_bytes) {
      char name[64];
      std::snprintf(name, sizeof name, "/%016llx.bin", static_cast<unsigned long long>(key.packed()));
      const std::string path = o_.disk_dir + name;
      write_entry(path, scratch_.feat);
      stats_.disk_bytes += bytes;
      disk_.emplace(key, path);
    }
    return scratch_.feat;
  }
  const Stats& stats() const { return stats_; }

 private:
  static size_t entry_bytes(const Features& f) {
    size_t n = 0;
    for (const auto& t : f) n += size_t(t.size()) * sizeof(T);
    return n;
  }
  void write_entry(const std::string& path, const Features& f) {
    if (shape_.empty())
      for (const auto& t : f) shape_.push_back(dims_of(t));
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    for (const auto& t : f) out.write(reinterpret_cast<const char*>(t.data()), std::streamsize(t.size() * sizeof(T)));
    out.close();
    if (!out) fail(path, ": cannot write a feature cache entry (disk full? lower model.feature_cache_disk_mib)");
  }
  void read_entry(const std::string& path, Features& f) {
    std::ifstream in(path, std::ios::binary);
    for (size_t k = 0; k < 4; ++k) {
      ensure_shape(f[k], shape_[k]);
      in.read(reinterpret_cast<char*>(f[k].data()), std::streamsize(f[k].size() * sizeof(T)));
    }
    if (!in || in.peek() != std::char_traits<char>::eof())
      fail(path, ": feature cache entry is damaged (changed while training?)");
  }

  FeatureCacheOptions o_;
  std::unordered_map<FeatureKey, Features, FeatureKeyHash> memory_;
  std::unordered_map<FeatureKey, std::string, FeatureKeyHash> disk_;
  std::vector<Shape<4>> shape_;
  nn::VitFeatures<T> scratch_;
  Stats stats_;
};

/// The features of a batch's three frame slots (0 the target, 1 and 2 the references t − k and
/// t + k), [B,384,h,w] × 4 each: every item's frame through its augmentation (the flip) and the
/// backbone, or from the cache.
template <typename T>
class VitBatchFeatures {
 public:
  using Features = std::array<Tensor4<T>, 4>;

  /// cache null: computed every time.
  void gather(VitVoModel<T>& model, KittiDataset& data, const Batch<T>& batch, VitFeatureCache<T>* cache) {
    const Index B = batch.tgt.dimension(0);
    const int k = data.options().frame_interval, W = data.options().width, H = data.options().height;
    for (Index i = 0; i < B; ++i) {
      const SampleId& id = batch.ids[size_t(i)];
      const AugmentParams& a = batch.augment[size_t(i)];
      const bool flip_only = a.scaled_width == W && a.scaled_height == H && a.crop_x == 0 && a.crop_y == 0;
      check(!cache || flip_only,
            "feature cache: a scaled crop changes the image, so its features cannot be reused; set "
            "augment.scale_crop to 0 or model.feature_cache to \"off\"");
      const int frames[3] = {id.target, id.target - k, id.target + k};
      for (int s = 0; s < 3; ++s) {
        auto compute = [&](nn::VitFeatures<T>& out) {
          const Image8& img = augment_image(data.frame_image(id.sequence, id.camera, frames[s]), a, scratch_);
          model.backbone_features(img, x_, out);
        };
        const Features* f = nullptr;
        if (cache) {
          f = &cache->get(FeatureKey{id.sequence, id.camera, frames[s], a.flip}, compute);
        } else {
          compute(own_);
          f = &own_.feat;
        }
        for (size_t l = 0; l < 4; ++l) {
          const Tensor4<T>& src = (*f)[l];
          Tensor4<T>& dst = slots_[size_t(s)][l];
          if (i == 0) ensure_shape(dst, {B, src.dimension(1), src.dimension(2), src.dimension(3)});
          check(src.dimension(0) == 1 && src.size() * B == dst.size(), "VitBatchFeatures: feature size changed");
          std::copy(src.data(), src.data() + src.size(), dst.data() + i * src.size());
        }
      }
    }
  }
  const Features& slot(int s) const { return slots_.at(size_t(s)); }

 private:
  std::array<Features, 3> slots_;
  AugmentScratch scratch_;
  Tensor4<T> x_;
  nn::VitFeatures<T> own_;
};

}  // namespace train
}  // namespace coprou
