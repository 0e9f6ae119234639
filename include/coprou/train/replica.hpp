// A second copy of a network, so that a training step can run two calls of the same network at
// once (train/step.hpp: the step's two threads each take a share of the DepthNet frames and of
// the PoseNet pairs). The copy has the network's weights and its own gradients, scratch and
// BatchNorm statistics:
//   prepare(net): the copy's parameters ← net's, its BatchNorm statistics and counters ← 0 (so
//                 that its training calls leave their contributions alone); its gradients are 0
//                 (zeroed when it is made, and by every add_gradients);
//   fold_statistics(net): net's BatchNorm statistics as if the copy's calls had run on net after
//                 net's own (BatchNorm2d::fold_running_stats);
//   add_gradients(net): net's gradients += the copy's, and the copy's ← 0.
// Which calls run on the copy is the caller's fixed rule, so every value is computed the same way
// at any thread count. A network type needs copy construction, `visit` and `for_each_batchnorm`.
// Costs per step: one copy of the weights and one pass over both gradients (elementwise, split
// over the threads), plus the copy's memory: the weights twice and the copy's scratch. With
// `borrow_weights` the copy reads the network's own weights instead (Param::borrowed: no copy of
// them, in time or memory; every layer of Net must read its parameters through Param::values(),
// as the CNN DepthNet's and PoseNet's do); the network's weights must then not change while the
// copy runs.
#pragma once

#include <algorithm>
#include <memory>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/nn/batchnorm.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace train {

template <typename T, typename Net>
class NetworkReplica {
 public:
  /// The copy, ready for this step of `net` (made on first use, and again whenever `net` is a
  /// different object or its tensors changed shape).
  Net& prepare(Net& net, bool borrow_weights = false) {
    refs(net, net_refs_);
    if (copy_) refs(*copy_, copy_refs_);
    if (!copy_ || source_ != &net || !same_layout() || borrowed_ != borrow_weights) {
      copy_ = std::make_unique<Net>(net);
      source_ = &net;
      borrowed_ = borrow_weights;
      refs(*copy_, copy_refs_);
      nn::zero_grad<T>(*copy_);
    }
    batchnorms(net, net_bns_);
    batchnorms(*copy_, copy_bns_);
    for (size_t i = 0; i < net_bns_.size(); ++i) copy_bns_[i]->training = net_bns_[i]->training;
    for (size_t i = 0; i < net_refs_.size(); ++i) {
      nn::ParamRef<T>& from = net_refs_[i];
      nn::ParamRef<T>& to = copy_refs_[i];
      if (to.kind == nn::ParamKind::counter) {
        *to.count = 0;
        continue;
      }
      T* value = to.value;
      const T* source = from.value;
      if (to.kind == nn::ParamKind::parameter && borrowed_)
        to.lend(source);  // again each step: `net`'s tensors may have moved
      else if (to.kind == nn::ParamKind::parameter)
        parallel_range(to.size, [&](int64_t b, int64_t e) { std::copy(source + b, source + e, value + b); });
      else
        std::fill_n(value, to.size, T(0));
    }
    return *copy_;
  }

  /// After the copy's forward calls: `net`'s BatchNorm statistics with the copy's folded in
  /// (`net` as given to the last `prepare`, whose lists of layers this uses).
  void fold_statistics(Net& net) {
    check(&net == source_, "NetworkReplica: fold_statistics of another network than prepare's");
    for (size_t i = 0; i < net_bns_.size(); ++i) net_bns_[i]->fold_running_stats(*copy_bns_[i]);
  }

  /// After the copy's backward calls: `net`'s gradients += the copy's, and the copy's ← 0
  /// (`net` as given to the last `prepare`, whose lists of tensors this uses).
  void add_gradients(Net& net) {
    check(&net == source_, "NetworkReplica: add_gradients of another network than prepare's");
    for (size_t i = 0; i < net_refs_.size(); ++i) {
      T* to = net_refs_[i].grad;
      T* from = copy_refs_[i].grad;
      if (!to) continue;
      parallel_range(net_refs_[i].size, [&](int64_t b, int64_t e) {
        for (int64_t j = b; j < e; ++j) {
          to[j] += from[j];
          from[j] = T(0);
        }
      });
    }
  }

  /// The copy `prepare` made (it must have been called).
  Net& copy() { return *copy_; }
  /// Frees the copy; the next `prepare` makes a new one.
  void release() {
    copy_.reset();
    source_ = nullptr;
    net_refs_.clear();
    copy_refs_.clear();
    net_bns_.clear();
    copy_bns_.clear();
  }

 private:
  static void refs(Net& n, std::vector<nn::ParamRef<T>>& out) {
    out.clear();
    n.visit("", nn::ParamVisitor<T>([&](nn::ParamRef<T>& r) { out.push_back(r); }));
  }
  static void batchnorms(Net& n, std::vector<nn::BatchNorm2d<T>*>& out) {
    out.clear();
    n.for_each_batchnorm([&](nn::BatchNorm2d<T>& bn) { out.push_back(&bn); });
  }
  bool same_layout() const {
    if (net_refs_.size() != copy_refs_.size()) return false;
    for (size_t i = 0; i < net_refs_.size(); ++i)
      if (net_refs_[i].kind != copy_refs_[i].kind || net_refs_[i].size != copy_refs_[i].size) return false;
    return true;
  }

  std::unique_ptr<Net> copy_;
  const Net* source_ = nullptr;
  bool borrowed_ = false;  // the copy reads source_'s weights (prepare's borrow_weights)
  // the tensors and BatchNorm layers of source_ and of the copy, listed by the last prepare
  std::vector<nn::ParamRef<T>> net_refs_, copy_refs_;
  std::vector<nn::BatchNorm2d<T>*> net_bns_, copy_bns_;
};

}  // namespace train
}  // namespace coprou
