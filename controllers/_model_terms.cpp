// The nominal model's terms of one control tick, from Pinocchio's C++ API in one call.
//
// TSIDController._terms needs, every tick, computeAllTerms, the CoM at the acceleration level and, for
// the two soles and the hand, their frame Jacobians, accelerations and placements: eleven Pinocchio
// calls, each paying the Python bindings' overhead (about 40 us of 90 on this project's machine). This
// module makes the same calls, on its own copy of the model, and writes the results into numpy arrays
// given once at construction. The calls are those of the Python bindings (the same libpinocchio), so the
// results are the same, bit for bit (tests/test_model_terms.py).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/compute-all-terms.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include <array>
#include <stdexcept>
#include <string>

namespace py = pybind11;
namespace pin = pinocchio;

namespace {

using Array = py::array_t<double, py::array::c_style>;

// A C-ordered float64 array of exactly ``shape``, or a clear error naming it.
double* buffer(Array& a, const char* name, std::initializer_list<py::ssize_t> shape) {
  py::buffer_info info = a.request(true);
  std::vector<py::ssize_t> want(shape);
  if (info.shape != want) {
    std::string s;
    for (auto n : want) s += (s.empty() ? "" : ", ") + std::to_string(n);
    throw std::invalid_argument(std::string("ModelTerms: output '") + name + "' must have shape (" + s + ")");
  }
  return static_cast<double*>(info.ptr);
}

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

template <typename Mat>
void put(const Mat& m, double* out) {  // into a C-ordered buffer of m's shape
  Eigen::Map<RowMajor>(out, m.rows(), m.cols()) = m;
}

}  // namespace

class ModelTerms {
 public:
  // ``model``: Model.saveToString() of the nominal model; ``feet``: the two sole frames; ``hand``: the
  // hand frame; ``out``: the output arrays (see compute), kept and written in place.
  ModelTerms(const std::string& model, std::array<pin::FrameIndex, 2> feet, pin::FrameIndex hand, py::dict out)
      : feet_(feet), hand_(hand) {
    model_.loadFromString(model);
    data_ = pin::Data(model_);
    check(feet[0]);
    check(feet[1]);
    check(hand);
    const auto nv = static_cast<py::ssize_t>(model_.nv);
    auto get = [&](const char* k) {  // the caller's own array (a converted copy would not be seen)
      py::object o = out[k];
      Array a = o.cast<Array>();
      if (a.ptr() != o.ptr())
        throw std::invalid_argument(std::string("ModelTerms: output '") + k +
                                    "' must be a C-ordered float64 numpy array");
      return a;
    };
    M_ = buffer(arrays_[0] = get("M"), "M", {nv, nv});
    nle_ = buffer(arrays_[1] = get("nle"), "nle", {nv});
    jcom_ = buffer(arrays_[2] = get("Jcom"), "Jcom", {3, nv});
    com_ = buffer(arrays_[3] = get("com"), "com", {3, 3});  // rows: CoM, its velocity, its acceleration
    jf_ = buffer(arrays_[4] = get("J_feet"), "J_feet", {2, 6, nv});
    af_ = buffer(arrays_[5] = get("a_feet"), "a_feet", {2, 6});
    hf_ = buffer(arrays_[6] = get("H_feet"), "H_feet", {2, 4, 4});
    jh_ = buffer(arrays_[7] = get("J_hand"), "J_hand", {6, nv});
    ah_ = buffer(arrays_[8] = get("a_hand"), "a_hand", {3});
    ph_ = buffer(arrays_[9] = get("p_hand"), "p_hand", {3});
    J_.setZero(6, model_.nv);
  }

  // The hand frame (the reach task's, set by the controller's reset).
  void set_hand(pin::FrameIndex hand) {
    check(hand);
    hand_ = hand;
  }

  // One tick at (q, v): computeAllTerms; the CoM, its velocity and its acceleration at v_dot = 0; per sole
  // its Jacobian and spatial acceleration (LOCAL_WORLD_ALIGNED) and its placement; the hand's Jacobian,
  // classical linear acceleration and position.
  void compute(py::array_t<double, py::array::c_style | py::array::forcecast> q,
               py::array_t<double, py::array::c_style | py::array::forcecast> v) {
    if (q.ndim() != 1 || q.shape(0) != model_.nq || v.ndim() != 1 || v.shape(0) != model_.nv)
      throw std::invalid_argument("ModelTerms.compute: q must have shape (" + std::to_string(model_.nq) +
                                  ",) and v (" + std::to_string(model_.nv) + ",)");
    Eigen::Map<const Eigen::VectorXd> qm(q.data(), model_.nq), vm(v.data(), model_.nv);
    pin::computeAllTerms(model_, data_, qm, vm);
    pin::centerOfMass(model_, data_, pin::ACCELERATION, false);
    put(data_.M, M_);
    put(data_.nle.transpose(), nle_);
    put(data_.Jcom, jcom_);
    put(data_.com[0].transpose(), com_);
    put(data_.vcom[0].transpose(), com_ + 3);
    put(data_.acom[0].transpose(), com_ + 6);
    const auto lwa = pin::LOCAL_WORLD_ALIGNED;
    const Eigen::Index nv = model_.nv;
    for (int k = 0; k < 2; ++k) {
      J_.setZero();
      pin::getFrameJacobian(model_, data_, feet_[k], lwa, J_);
      put(J_, jf_ + k * 6 * nv);
      put(pin::getFrameAcceleration(model_, data_, feet_[k], lwa).toVector().transpose(), af_ + 6 * k);
      put(pin::updateFramePlacement(model_, data_, feet_[k]).toHomogeneousMatrix(), hf_ + 16 * k);
    }
    J_.setZero();
    pin::getFrameJacobian(model_, data_, hand_, lwa, J_);
    put(J_, jh_);
    put(pin::getFrameClassicalAcceleration(model_, data_, hand_, lwa).linear().transpose(), ah_);
    put(pin::updateFramePlacement(model_, data_, hand_).translation().transpose(), ph_);
  }

 private:
  void check(pin::FrameIndex f) const {
    if (f >= static_cast<pin::FrameIndex>(model_.nframes))
      throw std::invalid_argument("ModelTerms: no frame " + std::to_string(f) + " in the model");
  }

  pin::Model model_;
  pin::Data data_;
  std::array<pin::FrameIndex, 2> feet_;
  pin::FrameIndex hand_;
  std::array<Array, 10> arrays_;  // the output arrays, kept alive
  double *M_, *nle_, *jcom_, *com_, *jf_, *af_, *hf_, *jh_, *ah_, *ph_;
  pin::Data::Matrix6x J_;
};

PYBIND11_MODULE(_model_terms, m) {
  m.doc() = "The nominal model's terms of one control tick, from Pinocchio's C++ API in one call.";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  py::class_<ModelTerms>(m, "ModelTerms")
      .def(py::init<const std::string&, std::array<pin::FrameIndex, 2>, pin::FrameIndex, py::dict>(),
           py::arg("model"), py::arg("feet"), py::arg("hand"), py::arg("out"))
      .def("set_hand", &ModelTerms::set_hand, py::arg("hand"))
      .def("compute", &ModelTerms::compute, py::arg("q"), py::arg("v"));
}
