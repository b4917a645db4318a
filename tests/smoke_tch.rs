//! Foundation smoke test: libtorch links, computes, and views Rust memory zero-copy.

use tch::{Device, Kind, Tensor};

#[test]
fn tensor_op_computes() {
    tch::set_num_threads(1);
    let a = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
    let b = Tensor::from_slice(&[4.0f32, 5.0, 6.0]);
    let dot = (&a * &b).sum(Kind::Float).double_value(&[]);
    assert_eq!(dot, 32.0);
}

#[test]
fn from_blob_views_a_rust_buffer_without_copying() {
    let mut frame: Vec<u8> = (0..48u8).collect();
    let ptr = frame.as_mut_ptr();
    // SAFETY: `frame` outlives `view` and is not touched while the view exists.
    let view = unsafe { Tensor::from_blob(ptr, &[4, 4, 3], &[12, 3, 1], Kind::Uint8, Device::Cpu) };
    assert_eq!(
        view.data_ptr() as usize,
        ptr as usize,
        "from_blob copied the buffer"
    );
    assert_eq!(view.int64_value(&[1, 2, 0]), 18);
    // Writes through the view land in the Rust buffer: the memory is shared.
    let _ = view.get(0).get(0).get(0).fill_(200);
    drop(view);
    assert_eq!(frame[0], 200);
}
