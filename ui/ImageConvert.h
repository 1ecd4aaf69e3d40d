// SPDX-License-Identifier: GPL-3.0-or-later
// Camera frames to QImage without copying: the QImage keeps the frame alive through its cleanup
// function, so the engine's immutable frame is shared, never duplicated, on its way to the screen.
#pragma once

#include <QImage>

#include "devices/api/Camera.h"

namespace umanip {

/// A Grayscale8 (Mono8) or Grayscale16 (Mono16) view of frame; a null QImage for an empty or
/// unsupported frame. Any thread; the result may be painted on the GUI thread.
QImage toQImage(const FramePtr& frame);

}  // namespace umanip
