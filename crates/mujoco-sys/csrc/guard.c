/* Error guard for MuJoCo 2.2.2 engine calls.
 *
 * MuJoCo reports a fatal error through mju_error, which calls the process-global handler
 * mju_user_error and assumes that the handler never returns (if it does, the engine continues
 * past the error into undefined behaviour). MuJoCo's documented way out is setjmp/longjmp,
 * which is what its own model compiler does. This file does that entirely in C, so that no
 * Rust frame is ever unwound through, or jumped over:
 *
 *   - offbpg_guard_install() sets mju_user_error (and, for allocation tracking,
 *     mju_user_malloc/mju_user_free) once per process, before any model exists.
 *   - Every guarded call pushes a guard (a sigjmp_buf and the caller's message buffer) on a
 *     per-thread stack (_Thread_local), runs the engine call, and pops the guard.
 *   - The handler copies MuJoCo's message into the innermost guard of the calling thread and
 *     siglongjmps back to it; the guarded function then returns a non-zero code. Only C frames
 *     (the engine's and this file's) lie between the handler and the setjmp.
 *   - An error raised on a thread with no active guard cannot be returned to anybody: the
 *     handler prints the message to stderr and aborts (MuJoCo's default would exit(1)).
 *
 * Because the handler is process-global but the guard stack is thread-local, threads that run
 * engine calls concurrently each jump back to their own guard.
 *
 * Memory: while a guard with tracking is active, every block MuJoCo allocates through
 * mju_malloc on that thread is recorded, and blocks it frees are forgotten. On the error path
 * the blocks still recorded (for instance a half-built mjData) are freed; on success the record
 * is dropped. The in-memory MJCF loader frees its VFS on both paths. */

#define _POSIX_C_SOURCE 200809L

#include <setjmp.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define OFFBPG_OK 0
#define OFFBPG_ENGINE_ERROR 1
#define OFFBPG_VFS_ERROR 2

/* Blocks recorded per tracking guard before tracking gives up (then nothing is freed on the
 * error path, which can only leak, never double-free). mj_makeData allocates three. */
#define OFFBPG_MAX_TRACKED 64

typedef struct offbpg_guard {
  sigjmp_buf env;
  char* msg;
  int msg_len;
  int track;
  int ntracked;
  int overflow;
  void* tracked[OFFBPG_MAX_TRACKED];
  struct offbpg_guard* prev;
} offbpg_guard;

static _Thread_local offbpg_guard* tls_guard = NULL;
static _Thread_local long tls_released = 0;

static void copy_message(char* dst, int len, const char* src) {
  if (!dst || len <= 0) {
    return;
  }
  if (!src) {
    src = "(no message)";
  }
  strncpy(dst, src, (size_t)len - 1);
  dst[len - 1] = '\0';
}

static void offbpg_on_error(const char* msg) {
  offbpg_guard* g = tls_guard;
  if (!g) {
    fprintf(stderr, "MuJoCo error outside a guarded engine call: %s\n", msg ? msg : "");
    fflush(stderr);
    abort();
  }
  copy_message(g->msg, g->msg_len, msg);
  siglongjmp(g->env, 1);
}

/* The allocator MuJoCo uses when none is installed: 64-byte aligned, freed with free(). */
static void* offbpg_malloc(size_t size) {
  size_t rounded = (size + 63) & ~(size_t)63;
  void* p = aligned_alloc(64, rounded ? rounded : 64);
  offbpg_guard* g = tls_guard;
  if (p && g && g->track) {
    if (g->ntracked < OFFBPG_MAX_TRACKED) {
      g->tracked[g->ntracked++] = p;
    } else {
      g->overflow = 1;
    }
  }
  return p;
}

static void offbpg_free(void* p) {
  offbpg_guard* g = tls_guard;
  if (p && g && g->track) {
    for (int i = 0; i < g->ntracked; i++) {
      if (g->tracked[i] == p) {
        g->tracked[i] = g->tracked[--g->ntracked];
        break;
      }
    }
  }
  free(p);
}

void offbpg_guard_install(void) {
  mju_user_malloc = offbpg_malloc;
  mju_user_free = offbpg_free;
  mju_user_error = offbpg_on_error;
}

/* Frees what MuJoCo allocated inside a failed tracking guard. */
static void release_tracked(offbpg_guard* g) {
  if (!g->track || g->overflow) {
    return;
  }
  for (int i = 0; i < g->ntracked; i++) {
    free(g->tracked[i]);
    tls_released++;
  }
  g->ntracked = 0;
}

typedef void (*offbpg_body)(void* ctx);

/* Runs body(ctx) under a guard of this thread. Returns OFFBPG_OK, or OFFBPG_ENGINE_ERROR with
 * MuJoCo's message in msg. */
static int run_guarded(offbpg_body body, void* ctx, int track, char* msg, int msg_len) {
  offbpg_guard g;
  g.msg = msg;
  g.msg_len = msg_len;
  g.track = track;
  g.ntracked = 0;
  g.overflow = 0;
  g.prev = tls_guard;
  if (msg && msg_len > 0) {
    msg[0] = '\0';
  }
  /* g is not modified between here and a siglongjmp except through tls_guard (a pointer to
   * it), and its fields live in memory, so they are valid after the jump. */
  if (sigsetjmp(g.env, 0) != 0) {
    tls_guard = g.prev;
    release_tracked(&g);
    return OFFBPG_ENGINE_ERROR;
  }
  tls_guard = &g;
  body(ctx);
  tls_guard = g.prev;
  return OFFBPG_OK;
}

/* ---- (model, data) engine calls: mj_step, mj_forward, mj_kinematics, mj_resetData ... */

typedef void (*offbpg_md_fn)(const mjModel* m, mjData* d);

struct md_ctx {
  offbpg_md_fn fn;
  const mjModel* m;
  mjData* d;
};

static void md_body(void* p) {
  struct md_ctx* c = (struct md_ctx*)p;
  c->fn(c->m, c->d);
}

int offbpg_guard_md(offbpg_md_fn fn, const mjModel* m, mjData* d, char* msg, int msg_len) {
  struct md_ctx c = {fn, m, d};
  return run_guarded(md_body, &c, 0, msg, msg_len);
}

/* ---- mj_jacSite */

struct jac_ctx {
  const mjModel* m;
  const mjData* d;
  mjtNum* jacp;
  mjtNum* jacr;
  int site;
};

static void jac_body(void* p) {
  struct jac_ctx* c = (struct jac_ctx*)p;
  mj_jacSite(c->m, c->d, c->jacp, c->jacr, c->site);
}

int offbpg_guard_jac_site(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr,
                          int site, char* msg, int msg_len) {
  struct jac_ctx c = {m, d, jacp, jacr, site};
  return run_guarded(jac_body, &c, 0, msg, msg_len);
}

/* ---- mj_makeData (tracked: a half-built mjData is freed on the error path) */

struct make_ctx {
  const mjModel* m;
  mjData* out;
};

static void make_body(void* p) {
  struct make_ctx* c = (struct make_ctx*)p;
  c->out = mj_makeData(c->m);
}

int offbpg_guard_make_data(const mjModel* m, mjData** out, char* msg, int msg_len) {
  struct make_ctx c = {m, NULL};
  *out = NULL;
  int rc = run_guarded(make_body, &c, 1, msg, msg_len);
  if (rc == OFFBPG_OK) {
    *out = c.out;
  }
  return rc;
}

/* ---- mj_loadXML
 *
 * Errors inside the model compiler never reach our handler: the compiler installs its own
 * thread-local handler, longjmps back into itself, frees the half-built mjModel and reports the
 * message through `err` with a NULL result. Our guard catches whatever mju_error raises outside
 * the compiler (in practice an allocation failure). */

struct load_ctx {
  const char* filename;
  const mjVFS* vfs;
  char* err;
  int err_len;
  mjModel* out;
};

static void load_body(void* p) {
  struct load_ctx* c = (struct load_ctx*)p;
  c->out = mj_loadXML(c->filename, c->vfs, c->err, c->err_len);
}

int offbpg_guard_load_xml(const char* filename, mjModel** out, char* err, int err_len,
                          char* msg, int msg_len) {
  struct load_ctx c = {filename, NULL, err, err_len, NULL};
  *out = NULL;
  int rc = run_guarded(load_body, &c, 0, msg, msg_len);
  if (rc == OFFBPG_OK) {
    *out = c.out;
  }
  return rc;
}

/* Compiles an MJCF document of `size` bytes held in memory, as file `name` of a private VFS.
 * The VFS (about 2 MB, heap) and its file buffer are freed on every path. */
int offbpg_guard_load_xml_buffer(const char* name, const char* xml, int size, mjModel** out,
                                 char* err, int err_len, char* msg, int msg_len) {
  *out = NULL;
  if (msg && msg_len > 0) {
    msg[0] = '\0';
  }
  mjVFS* vfs = (mjVFS*)malloc(sizeof(mjVFS));
  if (!vfs) {
    copy_message(msg, msg_len, "could not allocate the in-memory file system");
    return OFFBPG_VFS_ERROR;
  }
  mj_defaultVFS(vfs);
  if (mj_makeEmptyFileVFS(vfs, name, size) != 0) {
    mj_deleteVFS(vfs);
    free(vfs);
    copy_message(msg, msg_len, "could not create the in-memory file");
    return OFFBPG_VFS_ERROR;
  }
  int idx = mj_findFileVFS(vfs, name);
  if (idx < 0) {
    mj_deleteVFS(vfs);
    free(vfs);
    copy_message(msg, msg_len, "the in-memory file vanished");
    return OFFBPG_VFS_ERROR;
  }
  memcpy(vfs->filedata[idx], xml, (size_t)size);
  struct load_ctx c = {name, vfs, err, err_len, NULL};
  int rc = run_guarded(load_body, &c, 0, msg, msg_len);
  mj_deleteVFS(vfs);
  free(vfs);
  if (rc == OFFBPG_OK) {
    *out = c.out;
  }
  return rc;
}

/* ---- test hooks */

struct raise_ctx {
  const char* text;
};

static void raise_body(void* p) {
  mju_error(((struct raise_ctx*)p)->text);
}

/* Calls mju_error(text) under a guard (returns OFFBPG_ENGINE_ERROR with text in msg). */
int offbpg_guard_raise(const char* text, char* msg, int msg_len) {
  struct raise_ctx c = {text};
  return run_guarded(raise_body, &c, 0, msg, msg_len);
}

struct nested_ctx {
  const char* text;
  char* inner_msg;
  int inner_len;
  int inner_rc;
};

static void nested_body(void* p) {
  struct nested_ctx* c = (struct nested_ctx*)p;
  c->inner_rc = offbpg_guard_raise(c->text, c->inner_msg, c->inner_len);
  mju_error("outer guard still active");
}

/* An error inside a nested guard returns to the inner guard only; the outer one then catches
 * its own error. Returns the outer code; *inner_rc gets the inner code. */
int offbpg_guard_raise_nested(const char* text, char* inner_msg, int inner_len, int* inner_rc,
                              char* msg, int msg_len) {
  struct nested_ctx c = {text, inner_msg, inner_len, -1};
  int rc = run_guarded(nested_body, &c, 0, msg, msg_len);
  *inner_rc = c.inner_rc;
  return rc;
}

struct alloc_ctx {
  size_t size;
  int nblocks;
};

static void alloc_body(void* p) {
  struct alloc_ctx* c = (struct alloc_ctx*)p;
  for (int i = 0; i < c->nblocks; i++) {
    void* block = mju_malloc(c->size);
    if (i == 0) {
      mju_free(block); /* freed by MuJoCo: must be forgotten, not freed twice */
    }
  }
  mju_error("error after allocating");
}

/* Allocates nblocks blocks through mju_malloc in a tracking guard (MuJoCo frees the first one
 * itself), then raises an error. Returns the code. */
int offbpg_guard_raise_after_alloc(int nblocks, char* msg, int msg_len) {
  struct alloc_ctx c = {256, nblocks};
  return run_guarded(alloc_body, &c, 1, msg, msg_len);
}

/* How many blocks the error paths of tracking guards have released on this thread. */
long offbpg_guard_released_count(void) {
  return tls_released;
}
