// KITTI and TUM pose files through parse_pose_text, the code behind read_pose_file,
// read_kitti_poses and read_tum_poses: automatic, KITTI and TUM on every input.
#include "coprou/io/pose_file.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  const std::string text = as_text(data, size);
  for (coprou::PoseFormat format : {coprou::PoseFormat::automatic, coprou::PoseFormat::kitti, coprou::PoseFormat::tum})
    accept_rejection([&] {
      const coprou::PoseFile f = coprou::parse_pose_text(text, kInputName, format);
      require(!f.poses.empty() && f.frames.size() == f.size() && f.lines.size() == f.size(),
              "a pose file has poses, each with a frame and a line");
      for (const Eigen::Matrix4d& T : f.poses) require(T.allFinite(), "poses are finite");
    });
  return 0;
}
