// KITTI calib.txt through parse_kitti_calib, the code behind read_kitti_calib, then the
// intrinsics of each camera as the dataset takes them.
#include "coprou/io/calib.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  accept_rejection([&] {
    const coprou::KittiCalib calib = coprou::parse_kitti_calib(as_text(data, size), kInputName);
    for (int camera = 0; camera < 4; ++camera)
      accept_rejection([&] {
        const Eigen::Matrix3d K = coprou::camera_intrinsics(calib, camera, kInputName);
        require(K.allFinite() && K(0, 0) > 0 && K(1, 1) > 0, "accepted intrinsics are finite with positive focals");
      });
  });
  return 0;
}
