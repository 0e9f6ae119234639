// The official nuScenes scene splits and the CoProU paper's split of the validation set.
//
// The official lists are facts of the dataset: the scene names of the devkit's `splits.py`
// (nutonomy/nuscenes-devkit, python-sdk/nuscenes/utils/splits.py, lists `train` (700 scenes),
// `val` (150) and `test` (150); read at commit 0334132be5ee074ab7b8d4269441a072ea244897). They are
// kept here as runs of consecutive scene numbers: {a, b} stands for scene-a … scene-b.
// The paper's split: the validation scenes without night scenes (135 of 150 in v1.0-trainval), in
// the official list's order; the first 70 validate, the remaining 65 are the test set.
#pragma once

#include <cstdio>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"

namespace coprou {
namespace nuscenes {

struct SceneRange {
  int first, last;
};

namespace splits_detail {
constexpr SceneRange kTrain[] = {
    {1, 2}, {4, 11}, {19, 34}, {41, 76}, {120, 135}, {138, 139}, {149, 152}, {154, 155}, {157, 168}, {170, 185},
    {187, 188}, {190, 196}, {199, 200}, {202, 204}, {206, 214}, {218, 220}, {222, 222}, {224, 264}, {283, 306},
    {315, 318}, {321, 321}, {323, 324}, {328, 328}, {347, 386}, {388, 403}, {405, 408}, {410, 459}, {461, 465},
    {467, 469}, {471, 472}, {474, 480}, {499, 502}, {504, 515}, {517, 518}, {525, 539}, {541, 546}, {566, 566},
    {568, 568}, {570, 578}, {580, 580}, {582, 600}, {639, 679}, {681, 681}, {683, 689}, {695, 698}, {700, 701},
    {703, 719}, {726, 728}, {730, 731}, {733, 741}, {744, 744}, {746, 747}, {749, 752}, {757, 765}, {767, 769},
    {786, 787}, {789, 792}, {803, 806}, {808, 813}, {815, 817}, {819, 822}, {847, 856}, {858, 858}, {860, 866},
    {868, 873}, {875, 878}, {880, 880}, {882, 903}, {945, 945}, {947, 947}, {949, 949}, {952, 953}, {955, 961},
    {975, 984}, {988, 992}, {994, 1025}, {1044, 1058}, {1074, 1102}, {1104, 1110},
};
constexpr SceneRange kVal[] = {
    {3, 3}, {12, 18}, {35, 36}, {38, 39}, {92, 110}, {221, 221}, {268, 278}, {329, 332}, {344, 346}, {519, 524},
    {552, 565}, {625, 627}, {629, 630}, {632, 638}, {770, 771}, {775, 775}, {777, 778}, {780, 784}, {794, 800},
    {802, 802}, {904, 917}, {919, 931}, {962, 963}, {966, 969}, {971, 972}, {1059, 1073},
};
constexpr SceneRange kTest[] = {
    {77, 91}, {111, 119}, {140, 140}, {142, 148}, {265, 266}, {279, 282}, {307, 314}, {333, 343}, {481, 498},
    {547, 551}, {601, 604}, {606, 624}, {827, 831}, {833, 842}, {844, 846}, {932, 933}, {935, 943}, {1026, 1043},
};

template <size_t N>
std::vector<std::string> names_of(const SceneRange (&ranges)[N]) {
  std::vector<std::string> out;
  for (const SceneRange& r : ranges)
    for (int k = r.first; k <= r.last; ++k) {
      char buf[16];
      std::snprintf(buf, sizeof buf, "scene-%04d", k);
      out.push_back(buf);
    }
  return out;
}
}  // namespace splits_detail

/// The scene names of an official split ("train", "val" or "test"), in the devkit's order.
inline std::vector<std::string> official_split(const std::string& split) {
  if (split == "train") return splits_detail::names_of(splits_detail::kTrain);
  if (split == "val") return splits_detail::names_of(splits_detail::kVal);
  if (split == "test") return splits_detail::names_of(splits_detail::kTest);
  fail("nuscenes: '", split, "' is not an official split (train, val, test)");
}

/// The paper's validation scenes are the first 70 day-time validation scenes in official order.
constexpr size_t kPaperValScenes = 70;

/// `day_val`: the validation scenes without night scenes, in official order. Returns its first
/// kPaperValScenes (`test` false) or the rest (`test` true).
inline std::vector<std::string> paper_split(const std::vector<std::string>& day_val, bool test) {
  const size_t cut = day_val.size() < kPaperValScenes ? day_val.size() : kPaperValScenes;
  return test ? std::vector<std::string>(day_val.begin() + static_cast<std::ptrdiff_t>(cut), day_val.end())
              : std::vector<std::string>(day_val.begin(), day_val.begin() + static_cast<std::ptrdiff_t>(cut));
}

}  // namespace nuscenes
}  // namespace coprou
