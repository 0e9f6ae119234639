// The training data in the KITTI odometry layout (SPEC §5):
//   ROOT/sequences/NN/image_2/%06d.png   (image_c for camera c; image_2 and image_3 are two
//                                          independent monocular videos, as the paper trains)
//   ROOT/sequences/NN/calib.txt          K of camera c = the left 3×3 of P_c
//   ROOT/poses/NN.txt                    optional: camera-to-world 3×4 a line
//   ROOT/sequences/NN/depth_2/%06d.png   optional (the synthetic benchmark): uint16 metres × 256
//   ROOT/sequences/NN/dynamic_2/%06d.png optional: uint8, 255 = moving object
// A sample is (sequence, camera, target t) with references t − k and t + k (k = frame interval),
// for every k ≤ t < N − k. Images are resized on load to width×height and K scaled with them
// (row 0 by width/W0, row 1 by height/H0, SPEC §2). Decoded, resized frames are kept in memory
// while the cache stays under `cache_bytes` (filled in the order frames are first asked for,
// never evicted). Loading is serial and every random draw is counter-based, so a batch is a pure
// function of (dataset, sample indices, seed, step): independent of threads and resumable.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/geometry/camera.hpp"
#include "coprou/io/calib.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/image_prep.hpp"
#include "coprou/io/png16.hpp"
#include "coprou/io/pose_file.hpp"

namespace coprou {
namespace train {

struct DatasetOptions {
  std::string root;
  std::vector<std::string> sequences;  ///< names under ROOT/sequences; empty = every folder there, sorted
  std::vector<int> cameras{2};         ///< KITTI camera numbers 0..3 (image_c/, P_c)
  int frame_interval = 1;              ///< k: references are t − k and t + k
  int width = 416, height = 128;       ///< network input size
  size_t cache_bytes = size_t(2) << 30;
  bool load_ground_truth = false;  ///< require ROOT/poses/NN.txt for every sequence, one pose per frame
};

struct AugmentOptions {
  bool flip = true;         ///< horizontal flip with probability ½
  double scale_crop = 0.15;  ///< scales drawn in [1, 1 + scale_crop] for x and y; 0 = off
  bool keep_original_intrinsics = false;  ///< return the un-augmented K (the released loader)
};

struct SampleId {
  int sequence = 0;  ///< index into KittiDataset::sequence_names()
  int camera = 2;
  int target = 0;  ///< frame t; the references are t − k and t + k
};

/// One sample's augmentation, shared by its target and both references. Identity: no flip,
/// scaled size = W×H, crop (0, 0).
struct AugmentParams {
  bool flip = false;
  int scaled_width = 0, scaled_height = 0;  ///< round(s_x·W) × round(s_y·H)
  int crop_x = 0, crop_y = 0;               ///< top-left of the W×H window in the scaled image
};

/// The seed of batch item `item` at `step`: hash64(hash64(seed, step), item), so an item's draw
/// depends only on these three numbers.
inline uint64_t augment_seed(uint64_t seed, int64_t step, int64_t item) {
  return hash64(hash64(seed, static_cast<uint64_t>(step)), static_cast<uint64_t>(item));
}

/// Draws, in this order: flip (uniform < ½, only if enabled), s_x and s_y uniform in
/// [1, 1 + scale_crop] independently (the released RandomScaleCrop), then the crop offsets
/// uniform integers in [0, round(s·W) − W].
inline AugmentParams draw_augment(const AugmentOptions& o, int width, int height, Rng& rng) {
  check(std::isfinite(o.scale_crop) && o.scale_crop >= 0 && o.scale_crop <= 1,
        "augment: scale_crop must be between 0 and 1, got ", o.scale_crop);
  AugmentParams a;
  a.flip = o.flip && rng.uniform() < 0.5;
  a.scaled_width = width;
  a.scaled_height = height;
  if (o.scale_crop > 0) {
    const double sx = rng.uniform(1.0, 1.0 + o.scale_crop), sy = rng.uniform(1.0, 1.0 + o.scale_crop);
    a.scaled_width = static_cast<int>(std::lround(sx * width));
    a.scaled_height = static_cast<int>(std::lround(sy * height));
    a.crop_x = static_cast<int>(rng.below(static_cast<uint64_t>(a.scaled_width - width + 1)));
    a.crop_y = static_cast<int>(rng.below(static_cast<uint64_t>(a.scaled_height - height + 1)));
  }
  return a;
}

/// K after the augmentation of a width×height image (SPEC §2): flip cx ← W − cx; scale row 0 by
/// the realised factor round(s_x·W)/W and row 1 by round(s_y·H)/H (the factors the image was
/// actually resized by); crop cx −= ox, cy −= oy.
inline Mat3<double> augment_intrinsics(const Mat3<double>& K, const AugmentParams& a, int width, int height) {
  Mat3<double> out = a.flip ? flip_intrinsics<double>(K, width) : K;
  out = scale_intrinsics<double>(out, double(a.scaled_width) / width, double(a.scaled_height) / height);
  return crop_intrinsics<double>(out, a.crop_x, a.crop_y);
}

struct AugmentScratch {
  Image8 flipped, scaled, cropped;
};

/// The augmented image: flip, bilinear resize to the scaled size, crop back to W×H. Returns
/// `src` itself for the identity, otherwise one of the scratch images (valid until the next call).
inline const Image8& augment_image(const Image8& src, const AugmentParams& a, AugmentScratch& s) {
  const Image8* cur = &src;
  if (a.flip) {
    flip_horizontal_into(*cur, s.flipped);
    cur = &s.flipped;
  }
  if (a.scaled_width != src.width || a.scaled_height != src.height) {
    resize_image_bilinear_into(*cur, a.scaled_width, a.scaled_height, s.scaled);
    cur = &s.scaled;
  }
  if (cur->width != src.width || cur->height != src.height || a.crop_x != 0 || a.crop_y != 0) {
    crop_image_into(*cur, a.crop_x, a.crop_y, src.width, src.height, s.cropped);
    cur = &s.cropped;
  }
  return *cur;
}

/// A Fisher–Yates permutation of [0, n) from Rng(hash64(seed, epoch)): for i = n−1 … 1 swap
/// order[i] with order[below(i + 1)].
inline std::vector<int64_t> epoch_order(uint64_t seed, int64_t epoch, int64_t n) {
  check(n > 0, "epoch_order: needs at least one sample");
  std::vector<int64_t> order(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) order[static_cast<size_t>(i)] = i;
  Rng rng(hash64(seed, static_cast<uint64_t>(epoch)));
  for (int64_t i = n - 1; i > 0; --i)
    std::swap(order[static_cast<size_t>(i)], order[rng.below(static_cast<uint64_t>(i + 1))]);
  return order;
}

/// The data order as a function of the global position p = step·B + i alone (resuming needs only
/// the step): epoch p / n, sample epoch_order(seed, epoch, n)[p % n]. Keeps the last permutation.
class SampleOrder {
 public:
  int64_t sample_index_for(uint64_t seed, int64_t n, int64_t global_position) {
    check(n > 0, "sample order: needs at least one sample");
    check(global_position >= 0, "sample order: negative position ", global_position);
    const int64_t epoch = global_position / n;
    if (!valid_ || seed != seed_ || n != n_ || epoch != epoch_) {
      order_ = epoch_order(seed, epoch, n);
      valid_ = true;
      seed_ = seed;
      n_ = n;
      epoch_ = epoch;
    }
    return order_[static_cast<size_t>(global_position % n)];
  }
  /// The sample indices of batch `step` (positions step·B … step·B + B − 1; a batch may span two epochs).
  void batch_indices(uint64_t seed, int64_t n, int64_t step, int batch_size, std::vector<int64_t>& out) {
    check(batch_size > 0, "sample order: batch size must be positive, got ", batch_size);
    out.resize(static_cast<size_t>(batch_size));
    for (int i = 0; i < batch_size; ++i) out[static_cast<size_t>(i)] = sample_index_for(seed, n, step * batch_size + i);
  }

 private:
  bool valid_ = false;
  uint64_t seed_ = 0;
  int64_t n_ = 0, epoch_ = 0;
  std::vector<int64_t> order_;
};

/// A batch of B samples, normalised (SPEC §2: (x/255 − 0.45)/0.225 per RGB channel).
template <typename T>
struct Batch {
  Tensor4<T> tgt;                ///< [B,3,H,W] frame t
  std::vector<Tensor4<T>> refs;  ///< 2 × [B,3,H,W]: frames t − k, t + k
  Tensor3<T> intrinsics;         ///< [B,3,3] K of the images as given (augmented unless kept original)
  std::vector<SampleId> ids;
  std::vector<AugmentParams> augment;  ///< what was applied to each item
};

namespace dataset_detail {
namespace fs = std::filesystem;

inline std::string frame_name(int t) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%06d.png", t);
  return buf;
}

/// Number of frames in `dir`: its .png files must be exactly 000000.png … (N−1).png.
inline int count_frames(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) fail(dir, ": folder not found");
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.path().extension() == ".png" && e.is_regular_file(ec)) names.push_back(e.path().filename().string());
  if (ec) fail(dir, ": cannot list the folder (", ec.message(), ")");
  if (names.empty()) fail(dir, ": no .png frames");
  std::sort(names.begin(), names.end());
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string& n = names[i];
    const bool numbered = n.size() == 10 && std::all_of(n.begin(), n.begin() + 6, [](char c) { return c >= '0' && c <= '9'; });
    if (!numbered) fail(dir, ": '", n, "' is not a frame name (expected %06d.png)");
    if (n != frame_name(static_cast<int>(i)))
      fail(dir, ": frame ", frame_name(static_cast<int>(i)), " is missing (frames must be numbered from 000000.png without gaps)");
  }
  return static_cast<int>(names.size());
}

inline void png_size(const std::string& path, int& width, int& height) {
  const std::vector<char> bytes = read_file_bytes(path);
  int channels = 0;
  coprou::detail::checked_image_info(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), path, width,
                                     height, channels);
}
}  // namespace dataset_detail

class KittiDataset {
 public:
  explicit KittiDataset(DatasetOptions options) : o_(std::move(options)) {
    namespace fs = std::filesystem;
    using dataset_detail::count_frames;
    check(!o_.root.empty(), "dataset: no root folder given");
    check(o_.width >= 1 && o_.height >= 1 && o_.width <= 16384 && o_.height <= 16384, "dataset: invalid size ",
          o_.width, "x", o_.height);
    check(o_.frame_interval >= 1, "dataset: frame interval must be at least 1, got ", o_.frame_interval);
    check(!o_.cameras.empty(), "dataset: no cameras given");
    for (size_t i = 0; i < o_.cameras.size(); ++i) {
      check(o_.cameras[i] >= 0 && o_.cameras[i] <= 3, "dataset: camera ", o_.cameras[i], " is not a KITTI camera (0..3)");
      for (size_t j = 0; j < i; ++j) check(o_.cameras[i] != o_.cameras[j], "dataset: camera ", o_.cameras[i], " given twice");
    }
    std::error_code ec;
    if (!fs::is_directory(o_.root, ec)) fail(o_.root, ": dataset root not found");
    const std::string seq_root = o_.root + "/sequences";
    if (!fs::is_directory(seq_root, ec)) fail(seq_root, ": folder not found (expected ROOT/sequences/NN/image_2/)");
    names_ = o_.sequences;
    if (names_.empty()) {
      for (const auto& e : fs::directory_iterator(seq_root, ec))
        if (e.is_directory(ec)) names_.push_back(e.path().filename().string());
      std::sort(names_.begin(), names_.end());
      if (names_.empty()) fail(seq_root, ": no sequences");
    }
    const int k = o_.frame_interval;
    poses_.resize(names_.size());
    for (size_t s = 0; s < names_.size(); ++s) {
      const std::string dir = seq_root + "/" + names_[s];
      if (!fs::is_directory(dir, ec)) fail(dir, ": sequence not found");
      const std::string calib_path = dir + "/calib.txt";
      if (!fs::is_regular_file(calib_path, ec)) fail(calib_path, ": calibration file not found");
      const KittiCalib calib = read_kitti_calib(calib_path);
      for (int cam : o_.cameras) {
        Folder f;
        f.dir = dir + "/image_" + std::to_string(cam);
        f.frames = count_frames(f.dir);
        f.K0 = camera_intrinsics(calib, cam, calib_path);
        dataset_detail::png_size(f.dir + "/000000.png", f.width0, f.height0);
        f.K = scale_intrinsics<double>(f.K0, double(o_.width) / f.width0, double(o_.height) / f.height0);
        for (int t = k; t < f.frames - k; ++t) samples_.push_back({static_cast<int>(s), cam, t});
        folders_.push_back(std::move(f));
      }
      if (o_.load_ground_truth) {
        const std::string path = pose_path(static_cast<int>(s));
        if (!fs::is_regular_file(path, ec)) fail(path, ": ground-truth poses not found");
        poses_[s] = read_kitti_poses(path).poses;
        for (int cam : o_.cameras)
          if (static_cast<int>(poses_[s]->size()) != folder(static_cast<int>(s), cam).frames)
            fail(path, ": ", poses_[s]->size(), " poses but ", folder(static_cast<int>(s), cam).dir, " has ",
                 folder(static_cast<int>(s), cam).frames, " frames");
      }
    }
    if (samples_.empty()) {  // name the longest folder, so that a one-frame sequence is easy to find
      const Folder& longest = *std::max_element(folders_.begin(), folders_.end(),
                                                [](const Folder& a, const Folder& b) { return a.frames < b.frames; });
      fail(o_.root, ": no training samples (every sequence has fewer than 2k+1 = ", 2 * k + 1, " frames; ",
           longest.dir, " has ", longest.frames, ")");
    }
  }

  const DatasetOptions& options() const { return o_; }
  int64_t size() const { return static_cast<int64_t>(samples_.size()); }
  const SampleId& sample(int64_t i) const {
    check(i >= 0 && i < size(), "dataset: sample ", i, " out of range (", size(), " samples)");
    return samples_[static_cast<size_t>(i)];
  }
  const std::vector<std::string>& sequence_names() const { return names_; }
  int frame_count(int seq, int camera) const { return folder(seq, camera).frames; }
  /// K at the network size width×height.
  Mat3<double> intrinsics(int seq, int camera) const { return folder(seq, camera).K; }
  /// K of the files as stored (before the resize on load).
  Mat3<double> original_intrinsics(int seq, int camera) const { return folder(seq, camera).K0; }
  size_t cache_bytes_used() const { return cache_used_; }

  /// Frame t of a sequence's camera, RGB, resized to width×height.
  Image8 load_frame(int seq, int camera, int t) { return frame(seq, camera, t); }
  /// The same without a copy: valid until the next call that loads a frame.
  const Image8& frame_image(int seq, int camera, int t) { return frame(seq, camera, t); }

  /// Camera-to-world poses of ROOT/poses/NN.txt, or nothing when the file is absent.
  std::optional<std::vector<Eigen::Matrix4d>> ground_truth_poses(int seq) const {
    folder(seq, o_.cameras[0]);  // range check
    if (poses_[static_cast<size_t>(seq)]) return poses_[static_cast<size_t>(seq)];
    std::error_code ec;
    const std::string path = pose_path(seq);
    if (!std::filesystem::is_regular_file(path, ec)) return std::nullopt;
    return read_kitti_poses(path).poses;
  }

  /// depth_2/t as metres ([H,W] at the network size, nearest-neighbour; 0 = no depth), if present.
  std::optional<Tensor2<float>> ground_truth_depth(int seq, int t) const {
    const std::string path = label_path(seq, t, "depth_2");
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) return std::nullopt;
    const Image16 d = resize_image16_nearest(read_png16(path), o_.width, o_.height);
    Tensor2<float> out(o_.height, o_.width);
    for (size_t i = 0; i < d.pixels.size(); ++i) out.data()[i] = static_cast<float>(d.pixels[i] / 256.0);
    return out;
  }

  /// dynamic_2/t (1 channel, 255 = moving object, nearest-neighbour to width×height), if present.
  std::optional<Image8> dynamic_mask(int seq, int t) const {
    const std::string path = label_path(seq, t, "dynamic_2");
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) return std::nullopt;
    return resize_image_nearest(read_image(path, 1), o_.width, o_.height);
  }

  /// Fills `out` with the samples `sample_indices` (item i ← samples[sample_indices[i]]),
  /// augmented when `augment` is given with the draw of Rng(augment_seed(aug_seed, step, i)).
  /// Reuses out's tensors (no allocation when B, H and W are unchanged) and the augmentation
  /// scratch; only frames that are not cached are decoded (and allocate) again.
  template <typename T>
  void load_batch(const std::vector<int64_t>& sample_indices, const AugmentOptions* augment, uint64_t aug_seed,
                  int64_t step, Batch<T>& out) {
    check(!sample_indices.empty(), "load_batch: no samples requested");
    const Index B = static_cast<Index>(sample_indices.size()), H = o_.height, W = o_.width;
    ensure_shape(out.tgt, {B, 3, H, W});
    out.refs.resize(2);
    for (auto& r : out.refs) ensure_shape(r, {B, 3, H, W});
    ensure_shape(out.intrinsics, {B, 3, 3});
    out.ids.resize(static_cast<size_t>(B));
    out.augment.resize(static_cast<size_t>(B));
    const std::array<T, 256> lut = normalization_lut<T>();
    const Index item = 3 * H * W;
    for (Index i = 0; i < B; ++i) {
      const SampleId& id = sample(sample_indices[static_cast<size_t>(i)]);
      AugmentParams a;
      a.scaled_width = o_.width;
      a.scaled_height = o_.height;
      if (augment) {
        Rng rng(augment_seed(aug_seed, step, i));
        a = draw_augment(*augment, o_.width, o_.height, rng);
      }
      const Mat3<double> K0 = intrinsics(id.sequence, id.camera);
      const Mat3<double> K = augment && !augment->keep_original_intrinsics ? augment_intrinsics(K0, a, o_.width, o_.height) : K0;
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) out.intrinsics(i, r, c) = static_cast<T>(K(r, c));
      const int k = o_.frame_interval;
      const int frames[3] = {id.target, id.target - k, id.target + k};
      T* dst[3] = {out.tgt.data() + i * item, out.refs[0].data() + i * item, out.refs[1].data() + i * item};
      for (int f = 0; f < 3; ++f) image_to_chw(augment_image(frame(id.sequence, id.camera, frames[f]), a, scratch_), lut, dst[f]);
      out.ids[static_cast<size_t>(i)] = id;
      out.augment[static_cast<size_t>(i)] = a;
    }
  }

 private:
  struct Folder {
    std::string dir;  ///< ROOT/sequences/NN/image_c
    int frames = 0, width0 = 0, height0 = 0;
    Mat3<double> K0, K;  ///< as stored; at the network size
  };

  const Folder& folder(int seq, int camera) const {
    check(seq >= 0 && seq < static_cast<int>(names_.size()), "dataset: sequence index ", seq, " out of range (",
          names_.size(), " sequences)");
    const auto it = std::find(o_.cameras.begin(), o_.cameras.end(), camera);
    check(it != o_.cameras.end(), "dataset: camera ", camera, " was not loaded");
    return folders_[static_cast<size_t>(seq) * o_.cameras.size() + static_cast<size_t>(it - o_.cameras.begin())];
  }
  std::string pose_path(int seq) const { return o_.root + "/poses/" + names_[static_cast<size_t>(seq)] + ".txt"; }
  std::string label_path(int seq, int t, const char* kind) const {
    check(t >= 0 && t < folder(seq, o_.cameras[0]).frames, "dataset: frame ", t, " out of range");
    return o_.root + "/sequences/" + names_[static_cast<size_t>(seq)] + "/" + kind + "/" + dataset_detail::frame_name(t);
  }

  /// The decoded, resized frame: from the cache, or decoded into it while it has room, or else
  /// into a scratch image valid until the next call.
  const Image8& frame(int seq, int camera, int t) {
    const Folder& f = folder(seq, camera);
    check(t >= 0 && t < f.frames, f.dir, ": frame ", t, " out of range (", f.frames, " frames)");
    const uint64_t key = (static_cast<uint64_t>(seq) << 34) | (static_cast<uint64_t>(camera) << 32) | static_cast<uint32_t>(t);
    const auto hit = cache_.find(key);
    if (hit != cache_.end()) return hit->second;
    const std::string path = f.dir + "/" + dataset_detail::frame_name(t);
    Image8 img = read_image(path, 3);
    if (img.width != f.width0 || img.height != f.height0)
      fail(path, ": image is ", img.width, "x", img.height, " but ", f.dir, "/000000.png is ", f.width0, "x", f.height0);
    if (img.width != o_.width || img.height != o_.height) {
      resize_image_bilinear_into(img, o_.width, o_.height, decoded_);
    } else {
      decoded_ = std::move(img);
    }
    const size_t bytes = decoded_.pixels.size() + sizeof(Image8) + 64;  // + node and bucket overhead, roughly
    if (cache_used_ + bytes > o_.cache_bytes) return decoded_;
    cache_used_ += bytes;
    return cache_.emplace(key, decoded_).first->second;
  }

  DatasetOptions o_;
  std::vector<std::string> names_;
  std::vector<Folder> folders_;  ///< [sequence][camera slot]
  std::vector<SampleId> samples_;
  std::vector<std::optional<std::vector<Eigen::Matrix4d>>> poses_;
  std::unordered_map<uint64_t, Image8> cache_;  ///< key: sequence, camera, frame; references stay valid
  size_t cache_used_ = 0;
  Image8 decoded_;
  AugmentScratch scratch_;
};

}  // namespace train
}  // namespace coprou
