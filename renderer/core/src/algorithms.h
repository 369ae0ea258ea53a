// The visibility algorithms, each in its own file, over the shared Pipeline.
#pragma once

#include "pipeline.h"

namespace hiviz {

// zbuffer.cpp: every primitive in the frustum scan converted, no occlusion culling.
void render_zbuffer(Pipeline& pipe);

// hzb.cpp: the hierarchical z-buffer (seed 2.1, 2.2); with `previous`, the temporal-coherence
// procedure (2.3). Returns the visible node set of this frame.
void render_hzb(Pipeline& pipe, const VisibleSet* previous, VisibleSet& visible);

}  // namespace hiviz
