// The malformed-input corpus (tests/data/malformed/): one file per case, one test per file, each
// asserting the exact one-line coprou::Error its reader gives. The cases here add to the inline
// ones of test_core (npy), test_safetensors, test_eval (pose files), test_train_data (calib) and
// test_train_loop (configs): empty, truncated and random files, absurd sizes, wrong JSON types, and
// the image reader, which had no malformed-input test.
#include <catch2/catch.hpp>

#include <string>

#include "coprou/io/npy.hpp"
#include "coprou/io/calib.hpp"
#include "coprou/io/image.hpp"
#include "coprou/io/png16.hpp"
#include "coprou/io/pose_file.hpp"
#include "coprou/io/safetensors.hpp"
#include "coprou/train/config.hpp"
#include "coprou/train/dataset.hpp"

using namespace coprou;

namespace {

std::string corpus(const std::string& name) { return std::string(COPROU_SOURCE_DIR) + "/tests/data/malformed/" + name; }

/// Runs `fn`, which must throw coprou::Error; returns its message.
template <typename Fn>
std::string error_of(Fn&& fn) {
  try {
    fn();
  } catch (const Error& e) {
    return e.what();
  }
  FAIL("no coprou::Error thrown");
  return "";
}

}  // namespace

// .npy ----------------------------------------------------------------------------------------

TEST_CASE("malformed: npy_empty.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_empty.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": not a .npy file (bad magic string)");
}

TEST_CASE("malformed: npy_random_bytes.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_random_bytes.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": not a .npy file (bad magic string)");
}

TEST_CASE("malformed: npy_truncated_header.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_truncated_header.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": truncated .npy header");
}

TEST_CASE("malformed: npy_truncated_data.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_truncated_data.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": .npy data size 16 bytes does not match shape [4] of <f8 (32 bytes)");
}

TEST_CASE("malformed: npy_absurd_shape.npy (a petabyte, refused before any allocation)", "[malformed][npy]") {
  const std::string p = corpus("npy_absurd_shape.npy");
  CHECK(error_of([&] { read_npy(p); }) ==
        p + ": .npy data size 0 bytes does not match shape [65536,65536,65536] of <f4 (1125899906842624 bytes)");
}

TEST_CASE("malformed: npy_version9.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_version9.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": unsupported .npy format version 9");
}

TEST_CASE("malformed: npy_no_shape.npy", "[malformed][npy]") {
  const std::string p = corpus("npy_no_shape.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": .npy header has no 'shape' key");
}

// Found by tests/fuzz/fuzz_npy: a zero dimension made the element count 0, so the product of the
// others was never checked, and NpyArray::size() overflowed multiplying them.
TEST_CASE("malformed: npy_zero_dim_huge_shape.npy (0 x 2^32 x 2^32)", "[malformed][npy][fuzz]") {
  const std::string p = corpus("npy_zero_dim_huge_shape.npy");
  CHECK(error_of([&] { read_npy(p); }) == p + ": .npy shape [0,4294967296,4294967296] of <f4 is too large to be real");
}

// safetensors ---------------------------------------------------------------------------------

TEST_CASE("malformed: st_empty.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_empty.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) == p + ": not a safetensors file (0 bytes, no header length)");
}

TEST_CASE("malformed: st_header_length_past_end.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_header_length_past_end.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) ==
        p + ": safetensors header length 4096 runs past the end of the file (70 bytes)");
}

TEST_CASE("malformed: st_offsets_beyond_file.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_offsets_beyond_file.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) == p + ": tensor 'w': data_offsets [0,16] lie outside the data (8 bytes)");
}

TEST_CASE("malformed: st_offsets_negative.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_offsets_negative.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) == p + ": tensor 'w': data_offsets must be two non-negative integers");
}

TEST_CASE("malformed: st_wrong_dtype.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_wrong_dtype.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) ==
        p + ": tensor 'w': unsupported dtype 'I32' (need F32, F64, F16, BF16 or I64)");
}

TEST_CASE("malformed: st_dtype_not_string.safetensors", "[malformed][safetensors]") {
  const std::string p = corpus("st_dtype_not_string.safetensors");
  CHECK(error_of([&] { read_safetensors(p); }) == p + ": tensor 'w': dtype is not a string");
}

// PNG (through stb) ---------------------------------------------------------------------------

TEST_CASE("malformed: png_empty.png", "[malformed][image]") {
  const std::string p = corpus("png_empty.png");
  CHECK(error_of([&] { read_image(p); }) == p + ": empty file, not an image");
}

TEST_CASE("malformed: png_not_an_image.png", "[malformed][image]") {
  const std::string p = corpus("png_not_an_image.png");
  CHECK(error_of([&] { read_image(p); }) == p + ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
}

TEST_CASE("malformed: png_truncated.png", "[malformed][image]") {
  const std::string p = corpus("png_truncated.png");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": PNG IDAT chunk at byte 33 claims 369 bytes, more than the 172 left in the file, refused before decoding");
}

// Sizes are checked from the header before stb decodes: 100000 x 100000 is beyond a side, and a
// valid 12000 x 12000 header with a few bytes of data (it would inflate to 432 MB) beyond the
// pixel count.
TEST_CASE("malformed: png_absurd_dimensions.png (100000 x 100000)", "[malformed][image]") {
  const std::string p = corpus("png_absurd_dimensions.png");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": the image is 100000x100000, beyond the 16384 px a side and 134217728 pixels coprou reads");
}

TEST_CASE("malformed: png_inflates_huge.png (12000 x 12000 header, tiny data)", "[malformed][image]") {
  const std::string p = corpus("png_inflates_huge.png");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": the image is 12000x12000, beyond the 16384 px a side and 134217728 pixels coprou reads");
}

// The formats of the public proofs of concept of CVE-2021-42716 (a 16-bit PGM) and CVE-2023-45661
// (a GIF) — made here, the originals are not reachable — named .png: refused by the signature
// check, before any stb code runs.
TEST_CASE("malformed: image_pgm16.png (a 16-bit PGM)", "[malformed][image]") {
  const std::string p = corpus("image_pgm16.png");
  CHECK(error_of([&] { read_image(p); }) == p + ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
}

TEST_CASE("malformed: image_gif.png (a GIF)", "[malformed][image]") {
  const std::string p = corpus("image_gif.png");
  CHECK(error_of([&] { read_image(p); }) == p + ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
}

// Found by tests/fuzz/fuzz_image and fuzz_png16, refused before stb (2.27) decodes: a JPEG
// Huffman table with more codes than its 256 symbols (stb writes past its tables, as in
// CVE-2021-28021), and a PNG whose first IDAT chunk is empty (stb copies from a null pointer).
TEST_CASE("malformed: jpeg_huffman_overflow.jpg (379 Huffman codes)", "[malformed][image][fuzz]") {
  const std::string p = corpus("jpeg_huffman_overflow.jpg");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": JPEG Huffman table at byte 414 has 379 codes, more than 256, refused before decoding");
}

TEST_CASE("malformed: jpeg_huffman_past_end.jpg (a DHT segment longer than the file)", "[malformed][image][fuzz]") {
  const std::string p = corpus("jpeg_huffman_past_end.jpg");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": JPEG Huffman tables at byte 175 run past the end of the file, refused before decoding");
}

// Found by tests/fuzz/fuzz_image: a scan using a Huffman table that no DHT defined made stb decode
// with its uninitialised tables (the outcome depended on the inputs decoded before).
TEST_CASE("malformed: jpeg_undefined_huffman.jpg (a scan with no AC table)", "[malformed][image][fuzz]") {
  const std::string p = corpus("jpeg_undefined_huffman.jpg");
  CHECK(error_of([&] { read_image(p); }) ==
        p + ": JPEG scan at byte 595 uses AC Huffman table 0, which no earlier DHT defines, refused before decoding");
}

TEST_CASE("malformed: png_empty_idat.png (through read_image and read_png16)", "[malformed][image][fuzz]") {
  const std::string p = corpus("png_empty_idat.png");
  const std::string expected = p + ": PNG with an empty IDAT chunk (at byte 33), refused before decoding";
  CHECK(error_of([&] { read_image(p); }) == expected);
  CHECK(error_of([&] { read_png16(p); }) == expected);
}

// Found by tests/fuzz/fuzz_image as a timeout: stb allocates an IDAT chunk's claimed length (here
// 1.5 GiB, from a 93-byte file) before it reads the data.
TEST_CASE("malformed: png_idat_past_end.png (an IDAT chunk claiming 1.5 GiB)", "[malformed][image][fuzz]") {
  const std::string p = corpus("png_idat_past_end.png");
  CHECK(error_of([&] { read_image(p); }) == p +
        ": PNG IDAT chunk at byte 33 claims 1610612754 bytes, more than the 52 left in the file, refused before decoding");
}

// The depth labels' reader makes the same checks as read_image before stb decodes.
TEST_CASE("malformed: read_png16 refuses a GIF and an absurd header size", "[malformed][image]") {
  const std::string gif = corpus("image_gif.png"), huge = corpus("png_inflates_huge.png");
  CHECK(error_of([&] { read_png16(gif); }) == gif + ": not a PNG or JPEG file (no PNG or JPEG signature at the start)");
  CHECK(error_of([&] { read_png16(huge); }) ==
        huge + ": the image is 12000x12000, beyond the 16384 px a side and 134217728 pixels coprou reads");
}

// pose files, times.txt, calib.txt ------------------------------------------------------------

TEST_CASE("malformed: pose_kitti_9_columns.txt", "[malformed][pose_file]") {
  const std::string p = corpus("pose_kitti_9_columns.txt");
  CHECK(error_of([&] { read_pose_file(p); }) == p + ":2: expected 12 numbers (or 13 with a leading frame index), got 9");
}

TEST_CASE("malformed: pose_kitti_nan.txt", "[malformed][pose_file]") {
  const std::string p = corpus("pose_kitti_nan.txt");
  CHECK(error_of([&] { read_kitti_poses(p); }) == p + ":2: non-finite value 'NaN'");
}

TEST_CASE("malformed: pose_tum_7_columns.txt", "[malformed][pose_file]") {
  const std::string p = corpus("pose_tum_7_columns.txt");
  CHECK(error_of([&] { read_pose_file(p); }) == p + ":2: expected 8 numbers (TUM: t tx ty tz qx qy qz qw), got 7");
}

TEST_CASE("malformed: times_two_columns.txt", "[malformed][pose_file]") {
  const std::string p = corpus("times_two_columns.txt");
  CHECK(error_of([&] { read_timestamps(p); }) == p + ":2: expected one timestamp, got 2 numbers");
}

TEST_CASE("malformed: calib_no_p2.txt", "[malformed][calib]") {
  const std::string p = corpus("calib_no_p2.txt");
  const KittiCalib c = read_kitti_calib(p);  // P0 and P1 are well-formed
  CHECK(error_of([&] { camera_intrinsics(c, 2, p); }) == p + ": no 'P2:' line (the intrinsics of camera 2)");
}

TEST_CASE("malformed: calib_p2_third_row.txt", "[malformed][calib]") {
  const std::string p = corpus("calib_p2_third_row.txt");
  const KittiCalib c = read_kitti_calib(p);
  CHECK(error_of([&] { camera_intrinsics(c, 2, p); }) == p + ":1: P2: the third row must start with 0 0 1 (got 0 0 2)");
}

// training configuration ----------------------------------------------------------------------

TEST_CASE("malformed: config_wrong_type.json", "[malformed][config]") {
  const std::string p = corpus("config_wrong_type.json");
  CHECK(error_of([&] { train::read_config(p); }) == p + ": key 'dataset.train_sequences' must be a list of strings");
}

TEST_CASE("malformed: config_unknown_key.json", "[malformed][config]") {
  const std::string p = corpus("config_unknown_key.json");
  CHECK(error_of([&] { train::read_config(p); }) == p + ": unknown key 'optimiser'");
}

TEST_CASE("malformed: config_truncated.json", "[malformed][config]") {
  const std::string p = corpus("config_truncated.json");
  const std::string m = error_of([&] { train::read_config(p); });
  // nlohmann's own text follows; its position and wording are checked, not its error number
  CHECK_THAT(m, Catch::StartsWith(p + ": not valid JSON (") && Catch::Contains("unexpected end of input"));
  CHECK(m.find('\n') == std::string::npos);
}

// datasets (a folder each: ROOT/sequences/00/{calib.txt,image_2/}) ------------------------------

namespace {
train::DatasetOptions corpus_dataset(const std::string& name) {
  train::DatasetOptions o;
  o.root = corpus(name);
  o.width = 16;
  o.height = 16;
  return o;
}
}  // namespace

TEST_CASE("malformed: dataset_one_frame (a sequence of one frame)", "[malformed][dataset]") {
  const train::DatasetOptions o = corpus_dataset("dataset_one_frame");
  CHECK(error_of([&] { train::KittiDataset d(o); }) ==
        o.root + ": no training samples (every sequence has fewer than 2k+1 = 3 frames; " + o.root +
            "/sequences/00/image_2 has 1)");
}

// Only frame 0's size is read when the dataset opens (reading every header of a KITTI sequence
// would read gigabytes); a frame of another size fails when it is loaded, naming both files.
TEST_CASE("malformed: dataset_mixed_sizes (frame 1 is 18x16, frame 0 16x16)", "[malformed][dataset]") {
  const train::DatasetOptions o = corpus_dataset("dataset_mixed_sizes");
  train::KittiDataset data(o);
  REQUIRE(data.size() == 1);
  const std::string dir = o.root + "/sequences/00/image_2";
  const std::string expected = dir + "/000001.png: image is 18x16 but " + dir + "/000000.png is 16x16";
  CHECK(error_of([&] { data.load_frame(0, 2, 1); }) == expected);
  train::Batch<float> batch;
  CHECK(error_of([&] { data.load_batch({0}, nullptr, 0, 0, batch); }) == expected);
}
