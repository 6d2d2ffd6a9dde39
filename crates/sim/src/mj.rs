//! Safe owners of MuJoCo's `mjModel` and `mjData`, the start-up version check and the
//! replacement error/warning handlers.
//!
//! # Error handling in MuJoCo 2.2.2
//!
//! `mju_error` (engine_util_errmem.c) first calls a thread-local handler that only MuJoCo's
//! model compiler installs (it `longjmp`s back into `mjCModel::Compile`, so XML and compile
//! errors end up in `mj_loadXML`'s error buffer), else `mju_user_error`, else it prints, appends
//! to `MUJOCO_LOG.TXT`, waits for Enter and calls `exit(1)`. If `mju_user_error` *returns*,
//! `mju_error` returns to its caller, which continues as if nothing happened: for instance
//! `mj_stackAlloc` then hands out memory past the end of the stack ("the behaviour is
//! undefined", says the API reference).
//!
//! So `mju_user_error` is owned by the C guard of `mujoco-sys` (`csrc/guard.c`), never by Rust.
//! Every engine call that can reach `mju_error` goes through one of its `offbpg_guard_*`
//! wrappers: the wrapper `sigsetjmp`s, pushes a guard on a per-thread stack and makes the call;
//! the handler copies MuJoCo's message into that guard's buffer and `siglongjmp`s back to it,
//! over C frames only, and the wrapper returns an error code. No Rust frame is ever unwound or
//! jumped over. [`Data`] turns the code into [`SimError::Engine`] carrying MuJoCo's message and
//! marks itself for a reset. An error raised outside any guard (only possible through the
//! `unsafe` raw pointers) prints the message and aborts.
//!
//! `mju_warning` goes to `mju_user_warning`, which we replace with a handler that keeps the
//! latest message per thread ([`take_last_warning`]) and writes no file. `mj_warning` prints only
//! the first occurrence of each kind but always bumps `d->warning[kind].number`, which is what
//! the environments check after every step.

use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::path::Path;
use std::ptr::NonNull;
use std::sync::{Arc, OnceLock};

use mujoco_sys as sys;

use crate::error::{Result, SimError};

thread_local! {
    static LAST_WARNING: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Copies a C message (NULL-safe).
///
/// # Safety
/// `msg` is NULL or points to a NUL-terminated string valid for the call.
unsafe fn message(msg: *const c_char) -> String {
    if msg.is_null() {
        return "(no message)".to_string();
    }
    // SAFETY: non-null and NUL-terminated by the caller's contract (MuJoCo passes a stack
    // buffer it terminated itself).
    unsafe { CStr::from_ptr(msg) }
        .to_string_lossy()
        .into_owned()
}

extern "C" fn on_mj_warning(msg: *const c_char) {
    // SAFETY: MuJoCo passes a NUL-terminated buffer.
    let text = unsafe { message(msg) };
    LAST_WARNING.with(|w| *w.borrow_mut() = Some(text));
}

/// The latest MuJoCo warning text raised on this thread, cleared by the call.
pub fn take_last_warning() -> Option<String> {
    LAST_WARNING.with(|w| w.borrow_mut().take())
}

/// Size of the buffers that receive MuJoCo's error messages (its own are 1000 bytes).
const MSG_LEN: usize = 1000;

/// A buffer for the guard's message (on the stack: engine calls run every physics step, and a
/// heap buffer per call cost more than a small model's `mj_kinematics`).
fn msg_buf() -> [u8; MSG_LEN] {
    [0u8; MSG_LEN]
}

/// Turns a guard result code into `Ok` or [`SimError::Engine`] with the message.
fn check_guard(call: &'static str, rc: i32, msg: &[u8]) -> Result<()> {
    if rc == sys::GUARD_OK {
        Ok(())
    } else {
        Err(SimError::Engine {
            call,
            message: err_text(msg),
        })
    }
}

/// Library version as `mj_version()` reports it (222 for 2.2.2) and its string.
pub fn library_version() -> (i32, String) {
    // SAFETY: both functions only read constants; the string is static and NUL-terminated.
    unsafe {
        let v = sys::mj_version();
        let s = message(sys::mj_versionString());
        (v, s)
    }
}

/// Checks the library version and installs the handlers, once per process. Every model
/// constructor calls it; calling it first at start-up gives the version error early.
pub fn init() -> Result<()> {
    static INIT: OnceLock<std::result::Result<(), (i32, String)>> = OnceLock::new();
    let r = INIT.get_or_init(|| {
        let (found, found_string) = library_version();
        check_version(found).map_err(|_| (found, found_string.clone()))?;
        // SAFETY: written once, before any model exists (every MuJoCo call in this crate goes
        // through a Model, whose constructor calls init first), so no engine code reads these
        // globals concurrently and nothing was allocated with another allocator. The warning
        // handler matches MuJoCo's `void (*)(const char*)` and never unwinds (a panic in an
        // `extern "C"` fn aborts).
        unsafe {
            sys::offbpg_guard_install();
            *std::ptr::addr_of_mut!(sys::mju_user_warning) = Some(on_mj_warning);
        }
        Ok(())
    });
    r.clone()
        .map_err(|(found, found_string)| SimError::Version {
            expected: sys::MUJOCO_VERSION,
            found,
            found_string,
        })
}

/// The version rule on its own (testable without a second library).
pub fn check_version(found: i32) -> Result<()> {
    if found == sys::MUJOCO_VERSION {
        Ok(())
    } else {
        Err(SimError::Version {
            expected: sys::MUJOCO_VERSION,
            found,
            found_string: format!("{}.{}.{}", found / 100, (found / 10) % 10, found % 10),
        })
    }
}

const ERR_LEN: usize = 1000;

/// Converts MuJoCo's error buffer to a string.
fn err_text(buf: &[u8]) -> String {
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let s = String::from_utf8_lossy(&buf[..end]).trim().to_string();
    if s.is_empty() {
        "unknown error (MuJoCo gave no message)".to_string()
    } else {
        s
    }
}

/// A compiled MuJoCo model, read-only after loading and shared between threads via `Arc`.
pub struct Model {
    ptr: NonNull<sys::mjModel>,
    origin: String,
}

// SAFETY: `mjModel` is a plain C struct with owned heap buffers and no thread affinity. After
// loading, this crate never mutates it (no `&mut` access is exposed and every engine function we
// call takes `const mjModel*`), so concurrent reads from several threads are data-race free,
// which is also MuJoCo's documented threading model (one model, one mjData per thread).
unsafe impl Send for Model {}
// SAFETY: see `Send`: shared access is read-only.
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: `ptr` came from mj_loadXML, is owned uniquely by this value and freed once.
        unsafe { sys::mj_deleteModel(self.ptr.as_ptr()) };
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("origin", &self.origin)
            .field("nq", &self.raw().nq)
            .field("nv", &self.raw().nv)
            .field("nu", &self.raw().nu)
            .finish()
    }
}

impl Model {
    /// Loads and compiles an MJCF file. Errors carry MuJoCo's message and the path.
    pub fn from_xml_path(path: &Path) -> Result<Arc<Model>> {
        init()?;
        // Checked first so that a missing file is reported as such, with the OS reason.
        std::fs::metadata(path).map_err(|source| SimError::ModelFile {
            path: path.to_path_buf(),
            source,
        })?;
        let origin = path.display().to_string();
        let cpath = path_cstring(path).ok_or_else(|| SimError::Xml {
            origin: origin.clone(),
            message: "the path contains a NUL byte".into(),
        })?;
        let mut err = vec![0u8; ERR_LEN];
        let mut msg = msg_buf();
        let mut ptr = std::ptr::null_mut();
        // SAFETY: `cpath` is NUL-terminated, `err` and `msg` are writable for the lengths
        // passed, and `ptr` is a valid out-pointer.
        let rc = unsafe {
            sys::offbpg_guard_load_xml(
                cpath.as_ptr(),
                &mut ptr,
                err.as_mut_ptr().cast(),
                ERR_LEN as i32,
                msg.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        check_guard("mj_loadXML", rc, &msg)?;
        Self::wrap(ptr, origin, &err)
    }

    /// Compiles an MJCF document held in memory; `label` names it in errors (e.g. the
    /// built-in model's file name). Files it includes cannot be resolved.
    pub fn from_xml_str(xml: &str, label: &str) -> Result<Arc<Model>> {
        init()?;
        let origin = label.to_string();
        let bytes = xml.as_bytes();
        if bytes.contains(&0) {
            return Err(SimError::Xml {
                origin,
                message: "the document contains a NUL byte".into(),
            });
        }
        let size = i32::try_from(bytes.len()).map_err(|_| SimError::Xml {
            origin: origin.clone(),
            message: format!("the document is too large ({} bytes)", bytes.len()),
        })?;
        let name = c"offbpg_model.xml";
        let mut err = vec![0u8; ERR_LEN];
        let mut msg = msg_buf();
        let mut ptr = std::ptr::null_mut();
        // SAFETY: `name` is NUL-terminated, `bytes` is readable for `size` bytes, `err` and
        // `msg` are writable for the lengths passed and `ptr` is a valid out-pointer. The guard
        // copies the document into a VFS of its own and frees it on every path.
        let rc = unsafe {
            sys::offbpg_guard_load_xml_buffer(
                name.as_ptr(),
                bytes.as_ptr().cast(),
                size,
                &mut ptr,
                err.as_mut_ptr().cast(),
                ERR_LEN as i32,
                msg.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        if rc == sys::GUARD_VFS_ERROR {
            return Err(SimError::Xml {
                origin,
                message: err_text(&msg),
            });
        }
        check_guard("mj_loadXML", rc, &msg)?;
        Self::wrap(ptr, origin, &err)
    }

    fn wrap(ptr: *mut sys::mjModel, origin: String, err: &[u8]) -> Result<Arc<Model>> {
        match NonNull::new(ptr) {
            Some(ptr) => Ok(Arc::new(Model { ptr, origin })),
            None => Err(SimError::Xml {
                origin,
                message: err_text(err),
            }),
        }
    }

    /// Where the model came from (a path, or a label for in-memory models).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Read-only view of the raw struct.
    pub fn raw(&self) -> &sys::mjModel {
        // SAFETY: the pointer is valid for the life of self and never mutated.
        unsafe { self.ptr.as_ref() }
    }

    /// The raw model pointer.
    ///
    /// # Safety
    /// The pointer is valid while `self` lives. The caller must not write through it (the model
    /// is shared read-only between threads) and must make every engine call that can raise
    /// `mju_error` through a `mujoco_sys::offbpg_guard_*` wrapper: outside a guard an engine
    /// error aborts the process.
    pub(crate) unsafe fn as_ptr(&self) -> *const sys::mjModel {
        self.ptr.as_ptr()
    }

    /// Number of generalised coordinates.
    pub fn nq(&self) -> usize {
        self.raw().nq as usize
    }
    /// Number of degrees of freedom.
    pub fn nv(&self) -> usize {
        self.raw().nv as usize
    }
    /// Number of actuators.
    pub fn nu(&self) -> usize {
        self.raw().nu as usize
    }
    /// Number of bodies, world (id 0) included.
    pub fn nbody(&self) -> usize {
        self.raw().nbody as usize
    }
    /// Number of geoms.
    pub fn ngeom(&self) -> usize {
        self.raw().ngeom as usize
    }
    /// Physics timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }
    /// Integrator (`mjINT_EULER` = 0, `mjINT_RK4` = 1, ...).
    pub fn integrator(&self) -> i32 {
        self.raw().opt.integrator
    }

    /// Id of a named object of type `obj` (`mjOBJ_BODY`, `mjOBJ_JOINT`...), if present.
    pub fn name2id(&self, obj: ObjType, name: &str) -> Option<usize> {
        let c = CString::new(name).ok()?;
        // SAFETY: model pointer valid; `c` NUL-terminated. mj_name2id only reads and raises
        // no error.
        let id = unsafe { sys::mj_name2id(self.as_ptr(), obj as i32, c.as_ptr()) };
        usize::try_from(id).ok()
    }

    /// Name of object `id` of type `obj` (empty if unnamed or out of range).
    pub fn id2name(&self, obj: ObjType, id: usize) -> String {
        let Ok(id) = i32::try_from(id) else {
            return String::new();
        };
        // SAFETY: model pointer valid; mj_id2name raises no error and returns NULL for a bad id or a pointer into
        // the model's name buffer, NUL-terminated and alive as long as the model.
        unsafe {
            let p = sys::mj_id2name(self.as_ptr(), obj as i32, id);
            if p.is_null() {
                String::new()
            } else {
                CStr::from_ptr(p).to_string_lossy().into_owned()
            }
        }
    }

    /// Model array `ptr` of `n * width` elements as a slice.
    fn arr<T>(&self, ptr: *const T, n: usize, width: usize) -> &[T] {
        if n * width == 0 || ptr.is_null() {
            return &[];
        }
        // SAFETY: MuJoCo sizes every model array by one of its counts times a fixed width; the
        // callers pass that count and width. The buffer lives as long as the model.
        unsafe { std::slice::from_raw_parts(ptr, n * width) }
    }

    /// `jnt_qposadr[j]`: index of joint `j`'s first coordinate in qpos.
    pub fn jnt_qposadr(&self, j: usize) -> usize {
        self.arr(self.raw().jnt_qposadr, self.raw().njnt as usize, 1)[j] as usize
    }
    /// `jnt_dofadr[j]`: index of joint `j`'s first dof in qvel.
    pub fn jnt_dofadr(&self, j: usize) -> usize {
        self.arr(self.raw().jnt_dofadr, self.raw().njnt as usize, 1)[j] as usize
    }
    /// `jnt_type[j]` (`mjJNT_FREE`, `mjJNT_BALL`, `mjJNT_SLIDE`, `mjJNT_HINGE`).
    pub fn jnt_type(&self, j: usize) -> u32 {
        self.arr(self.raw().jnt_type, self.raw().njnt as usize, 1)[j] as u32
    }
    /// `body_parentid`.
    pub fn body_parentid(&self, b: usize) -> usize {
        self.arr(self.raw().body_parentid, self.nbody(), 1)[b] as usize
    }
    /// `body_pos[b]`: body frame offset in its parent frame.
    pub fn body_pos(&self, b: usize) -> [f64; 3] {
        let a = self.arr(self.raw().body_pos, self.nbody(), 3);
        [a[3 * b], a[3 * b + 1], a[3 * b + 2]]
    }
    /// Control range of actuator `i`, if it is control-limited.
    pub fn ctrl_range(&self, i: usize) -> Option<(f64, f64)> {
        let limited = self.arr(self.raw().actuator_ctrllimited, self.nu(), 1)[i] != 0;
        let r = self.arr(self.raw().actuator_ctrlrange, self.nu(), 2);
        limited.then(|| (r[2 * i], r[2 * i + 1]))
    }
    /// Number of joints.
    pub fn njnt(&self) -> usize {
        self.raw().njnt as usize
    }
    /// Number of sites.
    pub fn nsite(&self) -> usize {
        self.raw().nsite as usize
    }
    /// Number of mocap bodies.
    pub fn nmocap(&self) -> usize {
        self.raw().nmocap as usize
    }
    /// Range of joint `j`, if it is limited.
    pub fn jnt_range(&self, j: usize) -> Option<(f64, f64)> {
        let limited = self.arr(self.raw().jnt_limited, self.njnt(), 1)[j] != 0;
        let r = self.arr(self.raw().jnt_range, self.njnt(), 2);
        limited.then(|| (r[2 * j], r[2 * j + 1]))
    }
    /// `body_mocapid[b]`: index of body `b` among the mocap bodies, if it is one.
    pub fn body_mocapid(&self, b: usize) -> Option<usize> {
        usize::try_from(self.arr(self.raw().body_mocapid, self.nbody(), 1)[b]).ok()
    }
    /// `body_quat[b]`: body frame orientation in its parent frame (w, x, y, z).
    pub fn body_quat(&self, b: usize) -> [f64; 4] {
        let a = self.arr(self.raw().body_quat, self.nbody(), 4);
        [a[4 * b], a[4 * b + 1], a[4 * b + 2], a[4 * b + 3]]
    }
    /// `body_jntadr[b]`: id of body `b`'s first joint (meaningful when it has joints).
    pub fn body_jntadr(&self, b: usize) -> usize {
        self.arr(self.raw().body_jntadr, self.nbody(), 1)[b].max(0) as usize
    }
    /// `jnt_pos[j]`: joint anchor in its body's frame.
    pub fn jnt_pos(&self, j: usize) -> [f64; 3] {
        let a = self.arr(self.raw().jnt_pos, self.njnt(), 3);
        [a[3 * j], a[3 * j + 1], a[3 * j + 2]]
    }
    /// `jnt_axis[j]`: joint axis in its body's frame (unit length).
    pub fn jnt_axis(&self, j: usize) -> [f64; 3] {
        let a = self.arr(self.raw().jnt_axis, self.njnt(), 3);
        [a[3 * j], a[3 * j + 1], a[3 * j + 2]]
    }
    /// `site_bodyid[s]`: the body site `s` is attached to.
    pub fn site_bodyid(&self, s: usize) -> usize {
        self.arr(self.raw().site_bodyid, self.nsite(), 1)[s] as usize
    }
    /// `site_pos[s]`: site position in its body's frame.
    pub fn site_pos(&self, s: usize) -> [f64; 3] {
        let a = self.arr(self.raw().site_pos, self.nsite(), 3);
        [a[3 * s], a[3 * s + 1], a[3 * s + 2]]
    }
    /// `qpos0`: the reference configuration (joint angles are measured from it).
    pub fn qpos0(&self) -> &[f64] {
        self.arr(self.raw().qpos0, self.nq(), 1)
    }
    /// `body_jntnum[b]`: number of joints of body `b`.
    pub fn body_jntnum(&self, b: usize) -> usize {
        self.arr(self.raw().body_jntnum, self.nbody(), 1)[b] as usize
    }
    /// What actuator `i` drives: `Some(joint id)` for a joint transmission, `None` otherwise
    /// (tendon, site, slider-crank...).
    pub fn actuator_joint(&self, i: usize) -> Option<usize> {
        let ty = self.arr(self.raw().actuator_trntype, self.nu(), 1)[i] as u32;
        let id = self.arr(self.raw().actuator_trnid, self.nu(), 2)[2 * i];
        (ty == sys::mjTRN_JOINT && id >= 0).then_some(id as usize)
    }
    /// Gear of actuator `i` (first of its six gear entries).
    pub fn actuator_gear(&self, i: usize) -> f64 {
        self.arr(self.raw().actuator_gear, self.nu(), 6)[6 * i]
    }

    /// `actuator_trntype[i]` (`mjTRN_JOINT`, `mjTRN_TENDON`, ...) and the first transmission
    /// id (`actuator_trnid[2 i]`).
    pub fn actuator_trn(&self, i: usize) -> (u32, i32) {
        let ty = self.arr(self.raw().actuator_trntype, self.nu(), 1)[i] as u32;
        let id = self.arr(self.raw().actuator_trnid, self.nu(), 2)[2 * i];
        (ty, id)
    }
    /// `actuator_dyntype`, `actuator_gaintype` and `actuator_biastype` of actuator `i`.
    pub fn actuator_types(&self, i: usize) -> (u32, u32, u32) {
        let m = self.raw();
        let n = self.nu();
        (
            self.arr(m.actuator_dyntype, n, 1)[i] as u32,
            self.arr(m.actuator_gaintype, n, 1)[i] as u32,
            self.arr(m.actuator_biastype, n, 1)[i] as u32,
        )
    }
    /// The first three gain and bias parameters of actuator `i` (`gainprm`, `biasprm`; MuJoCo
    /// 2.2 stores ten of each).
    pub fn actuator_prm(&self, i: usize) -> ([f64; 3], [f64; 3]) {
        let g = &self.arr(self.raw().actuator_gainprm, self.nu(), MJ_NPRM)[MJ_NPRM * i..];
        let b = &self.arr(self.raw().actuator_biasprm, self.nu(), MJ_NPRM)[MJ_NPRM * i..];
        ([g[0], g[1], g[2]], [b[0], b[1], b[2]])
    }
    /// Force range of actuator `i`, if it is force-limited.
    pub fn force_range(&self, i: usize) -> Option<(f64, f64)> {
        let limited = self.arr(self.raw().actuator_forcelimited, self.nu(), 1)[i] != 0;
        let r = self.arr(self.raw().actuator_forcerange, self.nu(), 2);
        limited.then(|| (r[2 * i], r[2 * i + 1]))
    }
    /// Whether gravity acts: a non-zero `opt.gravity` that the disable flags do not switch off.
    pub fn gravity_on(&self) -> bool {
        let o = &self.raw().opt;
        o.gravity.iter().any(|g| *g != 0.0) && o.disableflags & sys::mjDSBL_GRAVITY as i32 == 0
    }
    /// Number of keyframes.
    pub fn nkey(&self) -> usize {
        self.raw().nkey as usize
    }
    /// Keyframe `k`: qpos, qvel, ctrl and mocap positions.
    pub fn keyframe(&self, k: usize) -> Keyframe {
        let m = self.raw();
        let nk = self.nkey();
        let (nq, nv, nu, nm) = (self.nq(), self.nv(), self.nu(), self.nmocap());
        Keyframe {
            name: self.id2name(ObjType::Key, k),
            qpos: self.arr(m.key_qpos, nk, nq)[k * nq..(k + 1) * nq].to_vec(),
            qvel: self.arr(m.key_qvel, nk, nv)[k * nv..(k + 1) * nv].to_vec(),
            ctrl: self.arr(m.key_ctrl, nk, nu)[k * nu..(k + 1) * nu].to_vec(),
            mocap_pos: self.arr(m.key_mpos, nk, 3 * nm)[3 * k * nm..3 * (k + 1) * nm].to_vec(),
        }
    }
    /// `dof_Madr` and `dof_parentid` (−1 for a root dof), the layout of the sparse `qM`.
    pub fn dof_tree(&self) -> (&[i32], &[i32]) {
        let m = self.raw();
        (
            self.arr(m.dof_Madr, self.nv(), 1),
            self.arr(m.dof_parentid, self.nv(), 1),
        )
    }
    /// Geoms of type plane attached to the world body that collide (contype or conaffinity
    /// set): their world position and normal (the floors and tables targets stay above).
    pub fn floor_planes(&self) -> Vec<([f64; 3], [f64; 3])> {
        let m = self.raw();
        let n = self.ngeom();
        let ty = self.arr(m.geom_type, n, 1);
        let body = self.arr(m.geom_bodyid, n, 1);
        let ct = self.arr(m.geom_contype, n, 1);
        let ca = self.arr(m.geom_conaffinity, n, 1);
        let pos = self.arr(m.geom_pos, n, 3);
        let quat = self.arr(m.geom_quat, n, 4);
        (0..n)
            .filter(|&g| {
                ty[g] as u32 == sys::mjGEOM_PLANE && body[g] == 0 && (ct[g] != 0 || ca[g] != 0)
            })
            .map(|g| {
                let q = &quat[4 * g..4 * g + 4];
                // The plane's normal is its local z axis rotated into the world.
                let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
                let normal = [
                    2.0 * (x * z + w * y),
                    2.0 * (y * z - w * x),
                    1.0 - 2.0 * (x * x + y * y),
                ];
                ([pos[3 * g], pos[3 * g + 1], pos[3 * g + 2]], normal)
            })
            .collect()
    }

    /// Every geom with what a viewer needs to draw it.
    pub fn geoms(&self) -> Vec<GeomInfo> {
        let m = self.raw();
        let n = self.ngeom();
        let ty = self.arr(m.geom_type, n, 1);
        let size = self.arr(m.geom_size, n, 3);
        let body = self.arr(m.geom_bodyid, n, 1);
        let pos = self.arr(m.geom_pos, n, 3);
        let quat = self.arr(m.geom_quat, n, 4);
        let rgba = self.arr(m.geom_rgba, n, 4);
        let group = self.arr(m.geom_group, n, 1);
        let contype = self.arr(m.geom_contype, n, 1);
        let conaffinity = self.arr(m.geom_conaffinity, n, 1);
        let dataid = self.arr(m.geom_dataid, n, 1);
        let nmesh = self.raw().nmesh.max(0) as usize;
        (0..n)
            .map(|g| GeomInfo {
                name: self.id2name(ObjType::Geom, g),
                kind: GeomKind::from_raw(ty[g]),
                size: [size[3 * g], size[3 * g + 1], size[3 * g + 2]],
                body: body[g] as usize,
                pos: [pos[3 * g], pos[3 * g + 1], pos[3 * g + 2]],
                quat: [
                    quat[4 * g],
                    quat[4 * g + 1],
                    quat[4 * g + 2],
                    quat[4 * g + 3],
                ],
                rgba: [
                    rgba[4 * g],
                    rgba[4 * g + 1],
                    rgba[4 * g + 2],
                    rgba[4 * g + 3],
                ],
                group: group[g],
                contype: contype[g],
                conaffinity: conaffinity[g],
                mesh: (ty[g] as u32 == sys::mjGEOM_MESH)
                    .then(|| usize::try_from(dataid[g]).ok())
                    .flatten()
                    .filter(|&k| k < nmesh),
            })
            .collect()
    }

    /// Every mesh as MuJoCo compiled it (`mesh_vert`, `mesh_face`): the vertices in the mesh's
    /// own frame, which the compiler re-centred on the mesh's centroid and turned onto its
    /// principal axes (a mesh geom's `pos`/`quat` place that frame in its body), and the
    /// triangles as vertex indices. Index `k` is the [`GeomInfo::mesh`] of the geoms that use it.
    pub fn meshes(&self) -> Vec<MeshData> {
        let m = self.raw();
        let n = m.nmesh.max(0) as usize;
        let vert = self.arr(m.mesh_vert, m.nmeshvert.max(0) as usize, 3);
        let face = self.arr(m.mesh_face, m.nmeshface.max(0) as usize, 3);
        let vadr = self.arr(m.mesh_vertadr, n, 1);
        let vnum = self.arr(m.mesh_vertnum, n, 1);
        let fadr = self.arr(m.mesh_faceadr, n, 1);
        let fnum = self.arr(m.mesh_facenum, n, 1);
        (0..n)
            .map(|k| {
                let (v0, nv) = (vadr[k].max(0) as usize, vnum[k].max(0) as usize);
                let (f0, nf) = (fadr[k].max(0) as usize, fnum[k].max(0) as usize);
                MeshData {
                    name: self.id2name(ObjType::Mesh, k),
                    vertices: vert[3 * v0..3 * (v0 + nv)]
                        .chunks_exact(3)
                        .map(|v| [v[0], v[1], v[2]])
                        .collect(),
                    // MuJoCo's face indices are relative to the mesh's first vertex.
                    faces: face[3 * f0..3 * (f0 + nf)]
                        .chunks_exact(3)
                        .map(|f| [f[0].max(0) as u32, f[1].max(0) as u32, f[2].max(0) as u32])
                        .collect(),
                }
            })
            .collect()
    }

    /// Body names by id (id 0 is `world`).
    pub fn body_names(&self) -> Vec<String> {
        (0..self.nbody())
            .map(|b| self.id2name(ObjType::Body, b))
            .collect()
    }

    /// The hinge and slide joints (one coordinate each; free and ball joints are left out), in
    /// joint-id order: name from the MJCF (`joint<j>` if unnamed), qpos and dof address.
    pub fn scalar_joints(&self) -> Vec<ScalarJoint> {
        (0..self.njnt())
            .filter(|&j| matches!(self.jnt_type(j), sys::mjJNT_HINGE | sys::mjJNT_SLIDE))
            .map(|j| {
                let name = self.id2name(ObjType::Joint, j);
                ScalarJoint {
                    name: if name.is_empty() {
                        format!("joint{j}")
                    } else {
                        name
                    },
                    qpos: self.jnt_qposadr(j),
                    dof: self.jnt_dofadr(j),
                }
            })
            .collect()
    }
}

/// A hinge or slide joint: one position coordinate and one degree of freedom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScalarJoint {
    /// Name in the MJCF (`joint<j>` if unnamed).
    pub name: String,
    /// Index of its coordinate in `qpos`.
    pub qpos: usize,
    /// Index of its degree of freedom in `qvel` and `qfrc_*`.
    pub dof: usize,
}

/// Gain and bias parameters per actuator in MuJoCo 2.2 (`mjNGAIN`, `mjNBIAS`).
const MJ_NPRM: usize = 10;

/// A keyframe of the model (`<keyframe><key .../>`).
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    pub name: String,
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    pub ctrl: Vec<f64>,
    pub mocap_pos: Vec<f64>,
}

fn path_cstring(path: &Path) -> Option<CString> {
    use std::os::unix::ffi::OsStrExt;
    CString::new(path.as_os_str().as_bytes()).ok()
}

/// MuJoCo object types used for name look-ups (values of `mjtObj`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum ObjType {
    Body = sys::mjOBJ_BODY as i32,
    Joint = sys::mjOBJ_JOINT as i32,
    Geom = sys::mjOBJ_GEOM as i32,
    Site = sys::mjOBJ_SITE as i32,
    Actuator = sys::mjOBJ_ACTUATOR as i32,
    Tendon = sys::mjOBJ_TENDON as i32,
    Key = sys::mjOBJ_KEY as i32,
    Mesh = sys::mjOBJ_MESH as i32,
}

/// Geom shape (MuJoCo `mjtGeom`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GeomKind {
    Plane,
    Hfield,
    Sphere,
    Capsule,
    Ellipsoid,
    Cylinder,
    Box,
    Mesh,
    Other(i32),
}

impl GeomKind {
    fn from_raw(t: i32) -> Self {
        match t as u32 {
            sys::mjGEOM_PLANE => GeomKind::Plane,
            sys::mjGEOM_HFIELD => GeomKind::Hfield,
            sys::mjGEOM_SPHERE => GeomKind::Sphere,
            sys::mjGEOM_CAPSULE => GeomKind::Capsule,
            sys::mjGEOM_ELLIPSOID => GeomKind::Ellipsoid,
            sys::mjGEOM_CYLINDER => GeomKind::Cylinder,
            sys::mjGEOM_BOX => GeomKind::Box,
            sys::mjGEOM_MESH => GeomKind::Mesh,
            _ => GeomKind::Other(t),
        }
    }
}

/// A geom as MuJoCo describes it, for drawing. Sizes are MuJoCo's: half-sizes and radii
/// (sphere: radius; capsule/cylinder: radius, half-length along local z; box: half-extents;
/// plane: half-extents x, y and grid spacing). `pos`/`quat` (w, x, y, z) are in the frame of
/// `body`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GeomInfo {
    pub name: String,
    pub kind: GeomKind,
    pub size: [f64; 3],
    pub body: usize,
    pub pos: [f64; 3],
    pub quat: [f64; 4],
    pub rgba: [f32; 4],
    /// MuJoCo's `group` (0–5): models put what is drawn and what collides in different groups
    /// (by convention 2 visual, 3 collision).
    pub group: i32,
    /// `contype` and `conaffinity`: the geom can collide where either is non-zero.
    pub contype: i32,
    pub conaffinity: i32,
    /// A mesh geom's mesh: its index in [`Model::meshes`].
    pub mesh: Option<usize>,
}

impl GeomInfo {
    /// Whether the geom takes part in collisions (`contype` or `conaffinity` non-zero); a geom
    /// that does not is only drawn.
    pub fn collides(&self) -> bool {
        self.contype != 0 || self.conaffinity != 0
    }
}

/// A compiled mesh (see [`Model::meshes`]): vertices (x, y, z) in the mesh frame and triangles
/// as indices into them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MeshData {
    pub name: String,
    pub vertices: Vec<[f32; 3]>,
    pub faces: Vec<[u32; 3]>,
}

/// World pose of a body frame: position and unit quaternion (w, x, y, z), MuJoCo's order.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct BodyPose {
    pub pos: [f64; 3],
    pub quat: [f64; 4],
}

/// Warning kinds that mean the simulation state can no longer be trusted.
pub const DIVERGENCE_WARNINGS: [(u32, &str); 6] = [
    (sys::mjWARN_BADQPOS, "bad qpos (NaN/inf or huge)"),
    (sys::mjWARN_BADQVEL, "bad qvel (NaN/inf or huge)"),
    (sys::mjWARN_BADQACC, "bad qacc (NaN/inf or huge)"),
    (sys::mjWARN_BADCTRL, "bad ctrl"),
    (
        sys::mjWARN_CONTACTFULL,
        "contact buffer full (nconmax too small)",
    ),
    (
        sys::mjWARN_CNSTRFULL,
        "constraint buffer full (njmax too small)",
    ),
];

/// Per-thread simulation state of one model.
pub struct Data {
    ptr: NonNull<sys::mjData>,
    model: Arc<Model>,
    /// Set when an engine error unwound out of a call: the data must be reset before use.
    poisoned: bool,
}

// SAFETY: an `mjData` is plain heap memory with no thread affinity; `Data` owns it uniquely and
// is not `Sync`, so it is used by one thread at a time. The `Arc<Model>` it holds is Send+Sync.
unsafe impl Send for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: `ptr` came from mj_makeData and is freed once, here.
        unsafe { sys::mj_deleteData(self.ptr.as_ptr()) };
    }
}

impl Data {
    /// Allocates data for `model` (at its reference configuration qpos0).
    pub fn new(model: &Arc<Model>) -> Result<Data> {
        let mut msg = msg_buf();
        let mut ptr = std::ptr::null_mut();
        // SAFETY: the model pointer is valid (mj_makeData only reads it), `msg` is writable for
        // MSG_LEN bytes and `ptr` is a valid out-pointer. On an engine error the guard frees
        // whatever mj_makeData had allocated.
        let rc = unsafe {
            sys::offbpg_guard_make_data(
                model.as_ptr(),
                &mut ptr,
                msg.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        check_guard("mj_makeData", rc, &msg)?;
        let ptr = NonNull::new(ptr).ok_or_else(|| SimError::DataAlloc {
            origin: model.origin().to_string(),
        })?;
        Ok(Data {
            ptr,
            model: Arc::clone(model),
            poisoned: false,
        })
    }

    /// The model this data belongs to.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// Read-only view of the raw struct.
    pub fn raw(&self) -> &sys::mjData {
        // SAFETY: valid for the life of self; `&self` excludes concurrent mutation.
        unsafe { self.ptr.as_ref() }
    }

    /// Raw pointers for the engine (used by the benchmark's raw loop).
    ///
    /// # Safety
    /// Both pointers are valid while `self` lives and belong together. The caller must not
    /// write through the model pointer, must not keep using the data pointer once `self` is
    /// borrowed again (the `&mut` borrow ends at the return, the exclusivity must not), and must
    /// make every engine call that can raise `mju_error` through a `mujoco_sys::offbpg_guard_*`
    /// wrapper, or accept that an engine error aborts the process. The caller also takes over
    /// [`Data::is_poisoned`]: this wrapper does not see errors it did not guard.
    pub unsafe fn raw_ptrs(&mut self) -> (*const sys::mjModel, *mut sys::mjData) {
        // SAFETY: forwarded contract.
        (unsafe { self.model.as_ptr() }, self.ptr.as_ptr())
    }

    /// Whether an engine error left this data mid-computation (cleared by [`Data::reset`]).
    pub fn is_poisoned(&self) -> bool {
        self.poisoned
    }

    fn call(&mut self, call: &'static str, f: sys::mjModelDataFn) -> Result<()> {
        let mut msg = msg_buf();
        // SAFETY: both pointers are valid and match (the data was made for this model); `&mut
        // self` gives exclusive access to the data and `msg` is writable for MSG_LEN bytes. If
        // MuJoCo raises an error, the guard jumps back into itself and returns the code; the
        // data is then marked poisoned until reset.
        let rc = unsafe {
            sys::offbpg_guard_md(
                f,
                self.model.as_ptr(),
                self.ptr.as_ptr(),
                msg.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        let r = check_guard(call, rc, &msg);
        if r.is_err() {
            self.poisoned = true;
        }
        r
    }

    /// `mj_resetData`: back to qpos0, zero velocities, controls, warnings and time.
    pub fn reset(&mut self) -> Result<()> {
        self.call("mj_resetData", sys::mj_resetData)?;
        self.poisoned = false;
        Ok(())
    }

    /// One physics step (`mj_step`).
    pub fn step(&mut self) -> Result<()> {
        if self.poisoned {
            return Err(poisoned("mj_step"));
        }
        self.call("mj_step", sys::mj_step)
    }

    /// Full forward dynamics without integration (`mj_forward`).
    pub fn forward(&mut self) -> Result<()> {
        if self.poisoned {
            return Err(poisoned("mj_forward"));
        }
        self.call("mj_forward", sys::mj_forward)
    }

    /// Forward kinematics only (`mj_kinematics`): body and geom poses from qpos.
    pub fn kinematics(&mut self) -> Result<()> {
        if self.poisoned {
            return Err(poisoned("mj_kinematics"));
        }
        self.call("mj_kinematics", sys::mj_kinematics)
    }

    fn slice(&self, ptr: *mut f64, n: usize) -> &[f64] {
        if n == 0 {
            return &[];
        }
        // SAFETY: MuJoCo allocates qpos (nq), qvel (nv), ctrl (nu), xpos (3 nbody) and xquat
        // (4 nbody) in the data buffer for the data's model; callers pass those sizes.
        unsafe { std::slice::from_raw_parts(ptr, n) }
    }

    fn slice_mut(&mut self, ptr: *mut f64, n: usize) -> &mut [f64] {
        if n == 0 {
            return &mut [];
        }
        // SAFETY: as in `slice`; `&mut self` makes the borrow exclusive.
        unsafe { std::slice::from_raw_parts_mut(ptr, n) }
    }

    /// Generalised positions.
    pub fn qpos(&self) -> &[f64] {
        self.slice(self.raw().qpos, self.model.nq())
    }
    /// Generalised positions, writable.
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        let (p, n) = (self.raw().qpos, self.model.nq());
        self.slice_mut(p, n)
    }
    /// Generalised velocities.
    pub fn qvel(&self) -> &[f64] {
        self.slice(self.raw().qvel, self.model.nv())
    }
    /// Actuator forces in generalised coordinates (`qfrc_actuator`, one per dof) of the last
    /// forward pass.
    pub fn qfrc_actuator(&self) -> &[f64] {
        self.slice(self.raw().qfrc_actuator, self.model.nv())
    }
    /// Generalised velocities, writable.
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        let (p, n) = (self.raw().qvel, self.model.nv());
        self.slice_mut(p, n)
    }
    /// Controls.
    pub fn ctrl(&self) -> &[f64] {
        self.slice(self.raw().ctrl, self.model.nu())
    }
    /// Controls, writable.
    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        let (p, n) = (self.raw().ctrl, self.model.nu());
        self.slice_mut(p, n)
    }
    /// Body frame positions in the world (3 per body), as of the last kinematics pass.
    pub fn xpos(&self) -> &[f64] {
        self.slice(self.raw().xpos, 3 * self.model.nbody())
    }
    /// Body frame orientations (w, x, y, z per body), as of the last kinematics pass.
    pub fn xquat(&self) -> &[f64] {
        self.slice(self.raw().xquat, 4 * self.model.nbody())
    }
    /// World pose of body `b`.
    pub fn body_pose(&self, b: usize) -> BodyPose {
        let p = &self.xpos()[3 * b..3 * b + 3];
        let q = &self.xquat()[4 * b..4 * b + 4];
        BodyPose {
            pos: [p[0], p[1], p[2]],
            quat: [q[0], q[1], q[2], q[3]],
        }
    }
    /// Site positions in the world (3 per site), as of the last kinematics pass.
    pub fn site_xpos(&self) -> &[f64] {
        self.slice(self.raw().site_xpos, 3 * self.model.nsite())
    }
    /// Mocap body positions (3 per mocap body), writable; read by the next kinematics pass.
    pub fn mocap_pos_mut(&mut self) -> &mut [f64] {
        let (p, n) = (self.raw().mocap_pos, 3 * self.model.nmocap());
        self.slice_mut(p, n)
    }
    /// Mocap body positions.
    pub fn mocap_pos(&self) -> &[f64] {
        self.slice(self.raw().mocap_pos, 3 * self.model.nmocap())
    }

    /// Kinematics and the composite-body quantities (`mj_kinematics`, `mj_comPos`) that the
    /// Jacobians need.
    pub fn kinematics_com(&mut self) -> Result<()> {
        if self.poisoned {
            return Err(poisoned("mj_kinematics"));
        }
        self.call("mj_kinematics", sys::mj_kinematics)?;
        self.call("mj_comPos", sys::mj_comPos)
    }

    /// `mj_jacSite`: the 3 × nv translational Jacobian of site `site` (row-major) into
    /// `jacp`, at the state of the last [`Data::kinematics_com`].
    pub fn jac_site(&mut self, site: usize, jacp: &mut [f64]) -> Result<()> {
        let nv = self.model.nv();
        if site >= self.model.nsite() || jacp.len() != 3 * nv {
            return Err(SimError::Dimension {
                what: "site Jacobian",
                expected: 3 * nv,
                found: jacp.len(),
            });
        }
        if self.poisoned {
            return Err(poisoned("mj_jacSite"));
        }
        let mut msg = msg_buf();
        // SAFETY: matching model and data pointers, `jacp` writable for 3 nv values (checked),
        // NULL jacr (not wanted), a site id in range (checked) and `msg` writable for MSG_LEN.
        let rc = unsafe {
            sys::offbpg_guard_jac_site(
                self.model.as_ptr(),
                self.ptr.as_ptr(),
                jacp.as_mut_ptr(),
                std::ptr::null_mut(),
                site as i32,
                msg.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        let r = check_guard("mj_jacSite", rc, &msg);
        if r.is_err() {
            self.poisoned = true;
        }
        r
    }

    /// Bias forces (Coriolis, centrifugal, gravity; `qfrc_bias`, one per dof) of the last
    /// forward pass.
    pub fn qfrc_bias(&self) -> &[f64] {
        self.slice(self.raw().qfrc_bias, self.model.nv())
    }
    /// The joint-space inertia `M[rows, cols]` (dense, row-major over `dofs` × `dofs`) from the
    /// sparse `qM` of the last forward pass, as `mj_fullM` unpacks it.
    pub fn mass_matrix(&self, dofs: &[usize], out: &mut [f64]) {
        let nv = self.model.nv();
        let nm = self.model.raw().nM as usize;
        let qm = self.slice(self.raw().qM, nm);
        let (madr, parent) = self.model.dof_tree();
        let n = dofs.len();
        out.iter_mut().for_each(|x| *x = 0.0);
        let index = |d: usize| dofs.iter().position(|&x| x == d);
        for i in 0..nv {
            let Some(r) = index(i) else { continue };
            let mut adr = madr[i] as usize;
            let mut j = i as i32;
            while j >= 0 {
                if let Some(c) = index(j as usize) {
                    out[r * n + c] = qm[adr];
                    out[c * n + r] = qm[adr];
                }
                j = parent[j as usize];
                adr += 1;
            }
        }
    }
    /// Position-dependent stages of the forward pass (`mj_fwdPosition`: kinematics, inertia,
    /// collision detection).
    pub fn forward_position(&mut self) -> Result<()> {
        if self.poisoned {
            return Err(poisoned("mj_fwdPosition"));
        }
        self.call("mj_fwdPosition", sys::mj_fwdPosition)
    }
    /// The contacts of the last collision pass that penetrate (distance below zero), as
    /// geom pairs.
    pub fn penetrations(&self) -> Vec<(usize, usize)> {
        let n = self.raw().ncon.max(0) as usize;
        if n == 0 || self.raw().contact.is_null() {
            return Vec::new();
        }
        // SAFETY: `contact` holds `ncon` filled entries after a collision pass (MuJoCo sizes it
        // by nconmax ≥ ncon); `&self` excludes concurrent mutation.
        let c = unsafe { std::slice::from_raw_parts(self.raw().contact, n) };
        c.iter()
            .filter(|c| c.dist < 0.0)
            .map(|c| (c.geom1.max(0) as usize, c.geom2.max(0) as usize))
            .collect()
    }
    /// Simulated time.
    pub fn time(&self) -> f64 {
        self.raw().time
    }
    /// How often warning `kind` (`mjWARN_*`) was raised since the last reset.
    pub fn warning_count(&self, kind: u32) -> i32 {
        self.raw().warning[kind as usize].number
    }
    /// The first divergence warning raised since the last reset, if any.
    pub fn divergence(&self) -> Option<(u32, &'static str)> {
        let w = &self.raw().warning;
        DIVERGENCE_WARNINGS
            .iter()
            .copied()
            .find(|&(k, _)| w[k as usize].number > 0)
    }
}

fn poisoned(call: &'static str) -> SimError {
    SimError::Engine {
        call,
        message: "the data was left inconsistent by an earlier engine error; reset it first".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TINY: &str = r#"<mujoco><worldbody><body><joint type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.5" size="0.05"/></body></worldbody></mujoco>"#;

    #[test]
    fn library_is_2_2_2() {
        let (v, s) = library_version();
        assert_eq!(v, 222, "linked MuJoCo reports {v} ({s})");
        assert!(init().is_ok());
    }

    #[test]
    fn version_mismatch_is_a_clear_error() {
        let e = check_version(310).unwrap_err().to_string();
        assert!(
            e.contains("310") && e.contains("222") && e.contains("libmujoco-dev"),
            "{e}"
        );
        assert!(check_version(222).is_ok());
    }

    /// `mju_error(text)` under the C guard, on this thread: (code, message).
    fn raise(text: &str) -> (i32, String) {
        init().unwrap();
        let text = CString::new(text).unwrap();
        let mut msg = msg_buf();
        // SAFETY: NUL-terminated text, message buffer writable for MSG_LEN bytes.
        let rc = unsafe {
            sys::offbpg_guard_raise(text.as_ptr(), msg.as_mut_ptr().cast(), MSG_LEN as i32)
        };
        (rc, err_text(&msg))
    }

    #[test]
    fn mju_error_returns_through_the_c_guard_and_the_process_survives() {
        let (rc, msg) = raise("deliberate test error");
        assert_eq!(rc, sys::GUARD_ENGINE_ERROR);
        assert_eq!(msg, "deliberate test error");
        // Again: the guard stack was popped, the handler still jumps to the new guard.
        assert_eq!(raise("second"), (sys::GUARD_ENGINE_ERROR, "second".into()));
        // A long message is truncated to the buffer, still NUL-terminated.
        let (_, long) = raise(&"x".repeat(3 * MSG_LEN));
        assert_eq!(long.len(), MSG_LEN - 1);
        // The engine still works afterwards.
        let m = Model::from_xml_str(TINY, "tiny").unwrap();
        let mut d = Data::new(&m).unwrap();
        d.step().unwrap();
    }

    #[test]
    fn nested_guards_each_catch_their_own_error() {
        init().unwrap();
        let text = c"inner failure";
        let (mut inner, mut outer) = (msg_buf(), msg_buf());
        let mut inner_rc = -1;
        // SAFETY: NUL-terminated text, buffers writable for the lengths passed.
        let rc = unsafe {
            sys::offbpg_guard_raise_nested(
                text.as_ptr(),
                inner.as_mut_ptr().cast(),
                MSG_LEN as i32,
                &mut inner_rc,
                outer.as_mut_ptr().cast(),
                MSG_LEN as i32,
            )
        };
        assert_eq!(inner_rc, sys::GUARD_ENGINE_ERROR);
        assert_eq!(err_text(&inner), "inner failure");
        assert_eq!(rc, sys::GUARD_ENGINE_ERROR);
        assert_eq!(err_text(&outer), "outer guard still active");
    }

    #[test]
    fn concurrent_errors_return_to_their_own_threads_guard() {
        let handles: Vec<_> = (0..4)
            .map(|t| {
                std::thread::spawn(move || {
                    for i in 0..500 {
                        let want = format!("thread {t} error {i}");
                        assert_eq!(raise(&want), (sys::GUARD_ENGINE_ERROR, want));
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
    }

    #[test]
    fn the_error_path_frees_what_mujoco_allocated_inside_the_guard() {
        init().unwrap();
        // SAFETY: reads a thread-local counter.
        let before = unsafe { sys::offbpg_guard_released_count() };
        let mut msg = msg_buf();
        // SAFETY: message buffer writable for MSG_LEN bytes.
        let rc = unsafe {
            sys::offbpg_guard_raise_after_alloc(5, msg.as_mut_ptr().cast(), MSG_LEN as i32)
        };
        assert_eq!(rc, sys::GUARD_ENGINE_ERROR);
        assert_eq!(err_text(&msg), "error after allocating");
        // SAFETY: as above.
        let after = unsafe { sys::offbpg_guard_released_count() };
        // Five blocks allocated, one freed by MuJoCo itself: four left for the guard to free.
        assert_eq!(after - before, 4);
        // A successful tracked call frees nothing: mj_makeData's blocks belong to the data.
        let m = Model::from_xml_str(TINY, "tiny").unwrap();
        let mut d = Data::new(&m).unwrap();
        d.step().unwrap();
        // SAFETY: as above.
        assert_eq!(unsafe { sys::offbpg_guard_released_count() }, after);
    }

    #[test]
    fn an_error_outside_any_guard_aborts_with_the_message() {
        const CHILD: &str = "SIM_MJ_TEST_RAISE_UNGUARDED";
        if std::env::var_os(CHILD).is_some() {
            init().unwrap();
            // SAFETY: a NUL-terminated literal. With no guard on this thread the handler prints
            // and aborts: this child process is meant to die here.
            unsafe { sys::mju_error(c"unguarded failure".as_ptr()) };
            return;
        }
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "mj::tests::an_error_outside_any_guard_aborts_with_the_message",
                "--test-threads=1",
            ])
            .env(CHILD, "1")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "the child survived: {stderr}");
        assert!(
            stderr.contains("MuJoCo error outside a guarded engine call: unguarded failure"),
            "{stderr}"
        );
    }

    #[test]
    fn runtime_stack_overflow_in_mj_step_is_caught_and_poisons_the_data() {
        let m = Model::from_xml_str(TINY, "tiny").unwrap();
        let mut d = Data::new(&m).unwrap();
        // Pretend the whole MuJoCo stack is in use, so mj_step's first mj_stackAlloc overflows
        // (MuJoCo 2.2.2 calls mju_error("Stack overflow") there).
        let nstack = d.raw().nstack;
        // SAFETY: writes one int field of our exclusively owned mjData; no engine call is made
        // through the raw pointer.
        unsafe { (*d.raw_ptrs().1).pstack = nstack };
        let e = d.step().unwrap_err().to_string();
        assert!(e.contains("mj_step") && e.contains("Stack overflow"), "{e}");
        assert!(d.is_poisoned());
        assert!(d.step().unwrap_err().to_string().contains("reset it first"));
        d.reset().unwrap();
        assert!(!d.is_poisoned());
        d.step().unwrap();
    }

    #[test]
    fn xml_errors_carry_mujocos_message_and_the_origin() {
        let e = Model::from_xml_str(
            "<mujoco><worldbody><geom type=\"bogus\"/></worldbody></mujoco>",
            "my label",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("my label"), "{e}");
        assert!(
            e.to_lowercase().contains("bogus") || e.contains("invalid"),
            "{e}"
        );
        let e = Model::from_xml_str("<mujoco><worldbody>", "truncated doc")
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated doc") && e.contains("XML"), "{e}");
    }

    #[test]
    fn file_errors_name_the_path() {
        let dir = std::env::temp_dir().join(format!("sim-mj-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.xml");
        let e = Model::from_xml_path(&missing).unwrap_err().to_string();
        assert!(
            e.contains("missing.xml") && e.contains("cannot read"),
            "{e}"
        );
        let bad = dir.join("bad.xml");
        std::fs::write(
            &bad,
            "<mujoco><worldbody><body><joint type=\"nope\"/></body></worldbody></mujoco>",
        )
        .unwrap();
        let e = Model::from_xml_path(&bad).unwrap_err().to_string();
        assert!(
            e.contains("bad.xml") && e.contains("MuJoCo could not load"),
            "{e}"
        );
        let good = dir.join("good.xml");
        std::fs::write(&good, TINY).unwrap();
        let m = Model::from_xml_path(&good).unwrap();
        assert_eq!((m.nq(), m.nv(), m.nbody()), (1, 1, 2));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn model_is_shared_across_threads_with_one_data_each() {
        let m = Model::from_xml_str(TINY, "tiny").unwrap();
        let run = |m: Arc<Model>| {
            let mut d = Data::new(&m).unwrap();
            d.qpos_mut()[0] = 0.3;
            for _ in 0..100 {
                d.step().unwrap();
            }
            d.qpos()[0]
        };
        let m2 = Arc::clone(&m);
        let h = std::thread::spawn(move || run(m2));
        let a = run(Arc::clone(&m));
        let b = h.join().unwrap();
        assert_eq!(a.to_bits(), b.to_bits());
        assert!(a != 0.3, "the pendulum should have moved");
    }
}
