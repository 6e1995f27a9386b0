/* The node core in a shared library, for tests that drive it frame by frame from Python (ctypes)
 * beside the reference node: one node, its frames handed to the caller's callback. */
#include <string.h>

#include "node_core.h"

typedef void (*host_frame_fn)(uint32_t id, const uint8_t *data, int len);

static ssp_workspace_t workspace;
static node_t node;
static host_frame_fn on_frame;

static int forward(void *ctx, uint32_t id, const uint8_t *data, size_t len)
{
    (void)ctx;
    if (on_frame)
        on_frame(id, data, (int)len);
    return 0;
}

void host_node_init(int fd, long idle_solve_ms, host_frame_fn cb);
void host_node_frame(uint32_t id, int special, const uint8_t *data, int len, long now_ms);
void host_node_poll(long now_ms);
void host_node_counters(long out[22]);
int host_node_workspace_bytes(void);

void host_node_init(int fd, long idle_solve_ms, host_frame_fn cb)
{
    on_frame = cb;
    node_init(&node, &workspace, fd, idle_solve_ms, forward, NULL);
}

void host_node_frame(uint32_t id, int special, const uint8_t *data, int len, long now_ms)
{
    node_frame(&node, id, special, data, (size_t)len, now_ms);
}

void host_node_poll(long now_ms)
{
    node_poll(&node, now_ms);
}

/* the counters in node_counters_t's order, frames_received .. segments_duplicate */
void host_node_counters(long out[22])
{
    const long *c = &node.c.frames_received;
    memcpy(out, c, 22 * sizeof(long));
}

int host_node_workspace_bytes(void)
{
    return (int)sizeof workspace;
}
