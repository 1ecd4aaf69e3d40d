// SPDX-License-Identifier: GPL-3.0-or-later
// The four ways thesis 5.2.3 fits the membrane model (4.40) to one compression cycle (loading,
// then unloading at the same speed), each followed by the reconstruction of the whole cycle's force
// it reports:
//   full     (4.40) over the whole cycle (Fig. 5.15);
//   split    the unloading fitted alone with b = 0 (a mass-spring), then b from the loading's error
//            against x' ("relating the error with the velocity in the first part", Fig. 5.16);
//            the reconstruction uses b on the loading and b = 0 on the unloading;
//   loading  the loading fitted alone, the unloading reconstructed with b = 0 (Fig. 5.17);
//   offset   (4.40) over the whole cycle on x*(t) = x(t) - A (1 - e^(-alpha t)) (5.2), t since the
//            contact: a membrane that does not recover (the holding gripper penetrates the egg).
//            The thesis reads A off the images (25 um) and does not say how it chose alpha; here
//            (A, alpha) minimise the fit's residual (variable projection: the model is linear in
//            theta for fixed (A, alpha); a log grid, then local refinement), so the variant needs
//            no outside measurement. A = 0 is in the grid: without an offset it reduces to full.
//            Ours (relaxation_aware) also tries a set that follows the largest indentation,
//            x* = x - s max x, and keeps the form with the smaller residual.
//
// force_error_pct, as 5.2.3 reports it ("the error ... is 10.72 percent of the measured one"):
// 100 rms(F - F_hat) / rms(F) over the scored samples (the cycle in contact, every variant on the
// same samples). The model's force is 0 where its x (x or x*) is not positive.
//
// Ours, relaxation-aware (MembraneFitOptions::relaxation_aware, on by default): a real membrane
// is not (4.40). Beside m, b, k1, k2 the least squares fit a relaxing (Maxwell) branch kr R_tau,
// linear in kr for a given tau, tau chosen by the residual (a log grid over 10 samples to half the
// cycle, then golden-section refinement); the branch enters only when its column keeps 1 % of its
// energy apart from the (4.40) columns (a short tau is a damping, a long one a stiffness). The
// reconstruction keeps it on either phase (b = 0 on the unloading of split and loading is about b
// only). The reported m, b, k1, k2 are then the membrane's own, not soaked with relaxation. A
// force sensor's hysteresis that flips with the direction is, at the thesis's constant speed in
// and out, exactly a damping (w sign(x') = (w / v) x'): it goes into b, for every method.
//
// Ours also (fitMembraneVariant with relaxation_aware; the thesis's method does none of it):
//  - the unloading's rows from where the force first falls to 0.5 % of its peak leave the fit: the
//    membrane has let go of the retreating probe (it pushes, never pulls). They stay scored, for
//    both methods alike (scored is the caller's: in contact by the encoders), and ours' model force
//    is never below 0 there or anywhere.
//  - full and split fit on x* = x - s max x, s by the residual (0 included: then it is x): a set
//    that follows the largest indentation, so the unloading's force reaches 0 while x > 0.
//  - loading fits the loading on x and reconstructs the unloading on u = (x - s max x) / (1 - s)
//    (x itself on the loading), s where the membrane let go: the loading's model (its b too) equals
//    the force measured at the first released row (the set read off the force and the encoders,
//    as the thesis read its offset off the images); m, b, k1, k2 are then reported on
//    x - s max x (the loading's divided by 1 - s, k2 by (1 - s)^3): the membrane's own.
//  - offset keeps, beside its own two forms, full's set form when its residual is smaller.
//  - a constant force in contact beside (4.40) (the rounded tip's onset, onset_uN).
//  - the residual's strongest line (a sinusoid at a fixed frequency: the bench's vibration moves
//    the probe against the membrane, which the force sees and the encoders do not), found by the
//    periodogram over the rows the variant fits, taken out of the force, and the variant fitted
//    again; the reconstruction adds it where the model presses (vibration_hz, vibration_uN).
//
// Derivatives are the Savitzky-Golay ones of fitMembrane (MembraneModel.h), never raw differences.
// Thread: pure functions.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/estimation/MembraneModel.h"

namespace umanip::est {

enum class MembraneVariant { Full, Split, Loading, Offset };

/// "full" | "split" | "loading" | "offset"; anything else is refused naming the value.
Expected<MembraneVariant> parseMembraneVariant(std::string_view name);
const char* membraneVariantName(MembraneVariant v);

/// One compression cycle, one entry per tick at rate_hz.
struct CycleSeries {
  double rate_hz = 0.0;
  std::vector<double> t_s;       ///< since the contact
  std::vector<double> force_uN;  ///< along the push
  std::vector<double> x_um;      ///< indentation from the encoders (0 at the contact)
  std::vector<bool> loading;     ///< before the reversal
  std::vector<bool> fit;         ///< may enter a fit (measured, away from the reversal, x > 0)
  std::vector<bool> scored;      ///< enters force_error_pct (measured, in contact)
};

struct VariantFit {
  MembraneVariant variant = MembraneVariant::Full;
  MembraneParams params;  ///< the reported m, b, k1, k2
  std::array<double, 4> se{};
  std::array<bool, 4> observable{};
  std::vector<std::string> notes;
  /// The main least-squares fit (full, loading, offset: the fit; split: the unloading's).
  MembraneFit fit;
  std::vector<double> x_model_um;    ///< the x the model sees (x*, offset; x otherwise)
  std::vector<double> predicted_uN;  ///< the variant's reconstruction, every sample
  double force_error_pct = 0.0;
  double residual_rms_uN = 0.0;  ///< rms(F - F_hat) over the scored samples
  int fit_samples = 0;
  double offset_um = 0.0;          ///< A of (5.2) (offset variant)
  double offset_rate_per_s = 0.0;  ///< alpha of (5.2)
  /// Ours: s of x* = x - s max x (a set following the largest indentation; full, split, loading's
  /// unloading, and offset when that form's residual is smaller; offset_um is then s max x), 0
  /// otherwise.
  double set_fraction = 0.0;
  /// The relaxing branch beside (4.40) (MembraneFitOptions::relaxation_aware): F_hat adds
  /// kr R_tau(t), dR/dt = x' - R / tau (a Maxwell branch: spring kr, time constant tau). 0 when not
  /// fitted or not separable.
  double relax_k_uN_per_um = 0.0;
  double relax_tau_s = 0.0;
  /// Ours: a constant force in contact beside (4.40) (a rounded tip's Hertz onset leaves k1 x
  /// short by about k1 x0 / 2 beyond a few x0). 0 when not fitted.
  double onset_uN = 0.0;
  /// Ours: the line of the force's residual taken as the bench's vibration (0: none found).
  double vibration_hz = 0.0;
  double vibration_uN = 0.0;  ///< its amplitude
};

/// Refuses mismatched series, a non-positive rate, no scored sample, a split or loading cycle
/// without the phase it fits, and the errors of fitMembrane.
Expected<VariantFit> fitMembraneVariant(const CycleSeries& cycle, MembraneVariant variant,
                                        const MembraneFitOptions& options = {});

/// 100 rms(F - F_hat) / rms(F) over the samples with scored[i] (NaN when none or rms(F) = 0).
double forceErrorPct(const std::vector<double>& force_uN, const std::vector<double>& predicted_uN,
                     const std::vector<bool>& scored);

}  // namespace umanip::est
