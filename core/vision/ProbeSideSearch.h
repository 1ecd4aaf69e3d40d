// SPDX-License-Identifier: GPL-3.0-or-later
// Finding the probe's tip in a side-view image without knowing where it is (the side-view
// template of Probe.h must be cut around the tip, and at the start of a session nothing but the
// image says where that is). In the side view the probe is a dark bar that enters the image from
// one border and ends inside it; the slide, seen edge-on, is a dark band across the whole view,
// with the spheres on it and anything touching it; a gripper is a bar too, but a thick one.
// Method: the image smoothed, the dark pixels (below threshold_fraction of the background level,
// as for the spheres) in connected components; a component is a candidate tool when it touches the
// image border but not two opposite borders (the slide does), and is long and thin along its
// principal axis (second moments). Its end is where that axis leaves the entry border farthest
// into the image; the tip is located to sub-pixel as the extreme, along the axis, of the half-level
// contour between the bar's darkest value near its end and the background: rays cast from inside
// the bar, one half-level crossing on each, the crossings within half a pixel of the farthest one
// averaged. Of the candidates the probe is the thinnest (a needle or a pipette beside a gripper's
// jaws), or the one entering from the border the operator names.
// A probe low over the slide reaches into the slide's blurred edge, and their components merge;
// then the search is tried again on the image divided by its grey closing (the background with the
// thin bar and the spheres' rings closed over), where the slide is background.
// What it cannot do: find a probe that touches a sphere on the slide or the slide itself (their
// components merge; the search then fails and is retried later), or tell the probe from a thinner
// bar of something else entering the view (name the border then).
// Free function, reentrant; any thread.
#pragma once

#include <cstdint>
#include <string_view>

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

enum class ImageBorder : std::uint8_t { Any, Left, Right, Top, Bottom };
std::string_view imageBorderName(ImageBorder b) noexcept;

struct ProbeSideSearchOptions {
  /// Dark pixels are below this fraction of the background level (the tip of a thin, blurred bar
  /// is only a little darker than the background: it must count).
  double threshold_fraction = 0.75;
  double smoothing_sigma_px = 1.0;
  /// A candidate tool is at least this long along its axis, and this many times longer than wide.
  double min_length_px = 30.0;
  double min_elongation = 4.0;
  /// The border the probe enters the view from (the operator knows); Any: the thinnest candidate.
  ImageBorder border = ImageBorder::Any;
  /// When something dark across the view (the slide) leaves no candidate, the search is tried
  /// again on the image divided by its grey closing over a square this wide (px; wider than the
  /// probe, narrower than the slide's ramp). 0: no second try.
  int flatten_kernel_px = 31;
};

struct SideProbe {
  double tip_u_px = 0.0;
  double tip_v_px = 0.0;
  double axis_angle_rad = 0.0;            ///< principal axis, from the entry border towards the tip
  double width_px = 0.0;                  ///< mean width (area / length of the component)
  double length_px = 0.0;                 ///< extent along the axis inside the image
  ImageBorder border = ImageBorder::Any;  ///< the border it enters from
  int candidates = 0;                     ///< candidate tools seen (diagnostics)
  bool background_flattened = false;      ///< found on the second try (the slide joined it)
};

/// The image divided by its grey closing over a kernel_px square, times `level` (same type as
/// the image, CV_8UC1 or CV_32FC1): dark structures narrower than the kernel (the probe, the
/// spheres' rings) stay, broad ones (the slide's edge-on band and its blurred ramp) become
/// background. A kernel_px of 0 returns a copy.
cv::Mat flattenBackground(const cv::Mat& image, int kernel_px, double level);

/// The probe's tip in a side-view image. Errors: bad image or options (InvalidArgument naming the
/// field), an all-black/saturated/flat image, no candidate tool (NotSupported, saying how many
/// dark components were seen and why each was refused).
Expected<SideProbe> findProbeSide(const cv::Mat& image, const ProbeSideSearchOptions& options = {});

}  // namespace umanip::vision
