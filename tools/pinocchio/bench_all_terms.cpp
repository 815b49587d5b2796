// Times Pinocchio's computeAllTerms on the arm model written by
// `golden.py save-model`: median nanoseconds per call over many batches, cycling
// through 64 random configurations as the Rust benchmark does.
#include <pinocchio/algorithm/compute-all-terms.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s MODEL.txt (from golden.py save-model)\n", argv[0]);
    return 2;
  }
  pinocchio::Model model;
  model.loadFromText(argv[1]);
  pinocchio::Data data(model);

  constexpr int kConfigurations = 64;
  std::srand(7);
  std::vector<Eigen::VectorXd> qs, vs;
  for (int i = 0; i < kConfigurations; ++i) {
    qs.push_back(pinocchio::randomConfiguration(model));
    vs.push_back(Eigen::VectorXd::Random(model.nv).cwiseProduct(model.velocityLimit));
  }

  constexpr int kBatches = 101;
  constexpr int kCallsPerBatch = 5000;
  std::vector<double> ns_per_call;
  for (int b = -5; b < kBatches; ++b) {  // the first batches only warm up
    const auto start = std::chrono::steady_clock::now();
    for (int i = 0; i < kCallsPerBatch; ++i) {
      const int k = i % kConfigurations;
      pinocchio::computeAllTerms(model, data, qs[k], vs[k]);
    }
    const auto stop = std::chrono::steady_clock::now();
    if (b >= 0) {
      ns_per_call.push_back(std::chrono::duration<double, std::nano>(stop - start).count() / kCallsPerBatch);
    }
  }
  std::nth_element(ns_per_call.begin(), ns_per_call.begin() + kBatches / 2, ns_per_call.end());
  // Read a result so the calls cannot be dropped.
  std::fprintf(stderr, "M(0,0) of the last call: %g\n", data.M(0, 0));
  std::printf("%.1f\n", ns_per_call[kBatches / 2]);
  return 0;
}
