// SPDX-License-Identifier: GPL-3.0-or-later
// The membrane force model of thesis 4.4: F = m x'' + b x' + k1 x + k2 x^3 (4.40), linear in
// theta = (m, b, k1, k2) (4.41), fitted to force (uN) and indentation x (um) sampled at a fixed
// rate, in batch (least squares) or online (the RLS of Rls.h, one sample per tick).
//
// Derivatives: x' and x'' come from a Savitzky-Golay (local polynomial) fit: at every sample a
// polynomial of `order` is fitted by least squares to the 2h+1 samples around it (a window shifted
// inward at the ends, same size) and differentiated there. Its noise gain (the standard deviation
// of x' or x'' per unit white noise on x, derivativeNoiseGain) falls as the window grows, roughly
// as rate / h^1.5 for x' and rate^2 / h^2.5 for x'': x'' is the one that amplifies noise (at 30 Hz
// with h = 4 and order 2, 0.005 um of encoder noise gives ~0.08 um/s^2), and the window is the
// bandwidth: anything faster than about 2h+1 samples (a velocity reversal in a few ms) is smeared
// over the window. x and x^3 enter the regressor as measured (no smoothing of the stiffness terms).
//
// Observability (why m may be reported as null): parameter j is kept when its regressor column
// carries information of its own: after projecting it on the other columns, the residual r_j must
// hold a fraction >= min_independence of the column's energy (not collinear), and its participation
// ratio (sum r^2)^2 / sum r^4 (the effective number of samples that excite it) must reach
// min_support (default 2 (2h+1), two derivative windows). A loading at constant speed has x'' = 0
// except at the direction change, where the estimated x'' is a smoothing artefact a few samples
// long: m is then unobservable, and reporting its least-squares value would report that artefact.
// The derivative columns must also stand above their noise floor: the rms of the residualised x''
// (x') column must reach min_snr times sigma_x g_a (sigma_x g_v), sigma_x the position noise
// (given, or estimated robustly from the data: 1.4826 MAD of x minus its Savitzky-Golay smoothing,
// divided by sqrt(1 - w0), w0 the smoothing's centre weight). Without it, a loading with no
// acceleration at all would "fit" m to the differentiated encoder noise, which has many samples of
// support. Unobservable parameters are fixed at 0, the others refitted without them, and the result
// says so.
//
// Errors in the regressor (noise on x'' most of all) bias the fit toward zero for that parameter
// (errors in variables); the standard errors assume the noise is in the force only.
//
// Thread: free functions are pure; an OnlineMembraneEstimator is used by one thread.
#pragma once

#include <array>
#include <deque>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/estimation/Rls.h"
#include "devices/api/Status.h"

namespace umanip::est {

/// The Savitzky-Golay window: 2 * half_window + 1 samples, a polynomial of `order` (2..5, and
/// 2 * half_window + 1 > order + 1).
struct LocalPolyOptions {
  int half_window = 4;
  int order = 2;
};
Status checkLocalPolyOptions(const LocalPolyOptions& o);

struct Kinematics {
  std::vector<double> v_um_s;
  std::vector<double> a_um_s2;
};

/// x' and x'' at every sample of x (um) sampled at rate_hz. Refuses a non-finite sample (naming its
/// index), a non-positive or non-finite rate, fewer samples than the window, or bad options.
Expected<Kinematics> differentiate(const std::vector<double>& x_um, double rate_hz,
                                   const LocalPolyOptions& options = {});

/// Standard deviations of the centred estimates of x' (first) and x'' (second) per unit of white
/// noise on x, at rate_hz (um/s and um/s^2 per um).
std::pair<double, double> derivativeNoiseGain(const LocalPolyOptions& options, double rate_hz);

struct MembraneParams {
  double m_uN_s2_per_um = 0.0;
  double b_uN_s_per_um = 0.0;
  double k1_uN_per_um = 0.0;
  double k2_uN_per_um3 = 0.0;
  Eigen::Vector4d vector() const {
    return {m_uN_s2_per_um, b_uN_s_per_um, k1_uN_per_um, k2_uN_per_um3};
  }
  static MembraneParams fromVector(const Eigen::Vector4d& t) { return {t(0), t(1), t(2), t(3)}; }
};

/// The parameter names in theta order: "m", "b", "k1", "k2".
extern const std::array<const char*, 4> kMembraneParamNames;

/// phi = (x'', x', x, x^3) (4.41).
Eigen::Vector4d membraneRegressor(double x_um, double v_um_s, double a_um_s2);
/// F = phi^T theta (4.40).
double predictForce(const MembraneParams& p, double x_um, double v_um_s, double a_um_s2);

struct MembraneFitOptions {
  LocalPolyOptions derivative;
  int min_samples = 12;            ///< in the fit (the used ones), at least 4
  int min_support = 0;             ///< 0: 2 (2 half_window + 1)
  double min_independence = 1e-6;  ///< see the header
  double min_snr = 3.0;            ///< derivative columns against their noise floor
  double position_noise_um = 0.0;  ///< sigma_x; 0: estimated from the data
  /// Parameters (theta order m, b, k1, k2) fixed at 0 by the caller, not fitted (the unloading of
  /// 5.2.3's second variant has b = 0); reported not observable, with a note that says why.
  std::array<bool, 4> fixed_zero{};
  /// The thesis's derivatives instead of Savitzky-Golay: backward differences of x (x' from two
  /// samples, x'' from three), for comparing with its method; the noise floors stay the SG ones.
  bool raw_differences = false;
  /// fitMembraneVariant only (MembraneVariants.h; fitMembrane ignores it): fit beside (4.40) a
  /// relaxing branch kr R_tau of a membrane that is not (4.40) (tau searched). The thesis's
  /// method does not (false).
  bool relaxation_aware = true;
};

struct MembraneFit {
  MembraneParams params;       ///< unobservable parameters are 0 (fixed, not fitted)
  std::array<double, 4> se{};  ///< standard errors; NaN for an unobservable parameter
  std::array<bool, 4> observable{};
  std::array<double, 4> support{};       ///< participation ratio of each residualised column
  std::array<double, 4> independence{};  ///< 1 - R^2 of each column on the others
  /// rms of each residualised column over its noise floor (x'' and x' only; inf for x, x^3).
  std::array<double, 4> snr{};
  double position_noise_um = 0.0;  ///< sigma_x used (given or estimated)
  std::vector<std::string> notes;  ///< one line per unobservable parameter: why
  int samples = 0;                 ///< used in the fit
  double residual_rms_uN = 0.0;    ///< measured - predicted over the used samples
  double force_rms_uN = 0.0;       ///< rms of the measured force over the used samples
  double condition = 0.0;          ///< of the column-scaled regressor of the kept columns
  /// Per input sample (all of them, used or not): x', x'' and the model's force.
  Kinematics kinematics;
  std::vector<double> predicted_uN;
};

/// Batch fit. force_uN and x_um have one entry per sample at rate_hz; `use` (empty: all) selects
/// the samples that enter the least squares (out of contact, say), while the derivatives are taken
/// over the whole series. Refuses mismatched lengths, a non-finite sample (naming the series and
/// the index), fewer than min_samples used samples, bad options, and a fit where no parameter is
/// observable.
Expected<MembraneFit> fitMembrane(const std::vector<double>& force_uN,
                                  const std::vector<double>& x_um, double rate_hz,
                                  const std::vector<bool>& use = {},
                                  const MembraneFitOptions& options = {});

/// Online form: one (force, x) pair per tick. The derivatives are the centred Savitzky-Golay ones,
/// so the estimator lags by half_window samples: each update fits the sample half_window ticks
/// back. An RLS (Rls.h) with forgetting lambda and a prior theta0 = 0 with weight delta (4.43): a
/// direction the data do not excite (m under constant speed) stays at the prior instead of being
/// fitted to noise. Samples with x <= 0 (out of contact) fill the window but are not fitted.
class OnlineMembraneEstimator {
 public:
  /// Refuses a bad rate, options, lambda outside (0, 1] or a negative delta.
  static Expected<OnlineMembraneEstimator> create(double rate_hz, LocalPolyOptions options = {},
                                                  double lambda = 1.0, double delta = 1e-6);
  /// Adds a sample; refuses a non-finite one (state unchanged). Returns true when the RLS updated.
  /// fit = false: the sample fills the derivative window but is not fitted itself (a row whose
  /// derivatives are known to be smoothing artefacts, near a velocity reversal).
  Expected<bool> update(double force_uN, double x_um, bool fit = true);
  /// Marks the last n samples added (not yet fitted: the estimator lags half_window samples) as
  /// not to be fitted, for a reversal noticed after the fact.
  void excludeRecent(int n);
  MembraneParams params() const { return MembraneParams::fromVector(m_rls.theta()); }
  long updates() const noexcept { return m_rls.updates(); }
  /// The a-priori prediction error of the last update (uN), NaN before one.
  double lastPriorErrorUN() const noexcept { return m_last_error; }
  /// Standard errors of (m, b, k1, k2): sigma^2 = the a-posteriori residuals' sum of squares over
  /// (updates - 4), times the diagonal of the inverse information (the prior included, so a
  /// direction the data do not excite has a huge one). NaN before five updates.
  std::array<double, 4> standardErrors() const;

 private:
  OnlineMembraneEstimator(Rls rls, double rate, LocalPolyOptions o, double lambda);
  Rls m_rls;
  double m_rate = 0.0;
  LocalPolyOptions m_opt;
  double m_lambda = 1.0;
  Eigen::MatrixXd m_central;  ///< 3 x (2h+1): smoothing, x', x'' weights at the centre
  struct Entry {
    double force_uN, x_um;
    bool fit;
  };
  std::deque<Entry> m_window;
  double m_last_error = 0.0;
  double m_sse_post = 0.0;
};

}  // namespace umanip::est
