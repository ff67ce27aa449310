//! KoopmanModel: load/validate a model file, encode, operators, rollouts.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::ndarray::Array3;
use numpy::IntoPyArray;
use numpy::{PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use crate::convert::{check_cols, out1, out2, vec1, vec2};
use crate::errors::PyMakoResult;
use mako_core::KoopmanModel;

#[pyclass(name = "KoopmanModel", module = "mako_rs._core", frozen)]
pub struct PyKoopmanModel {
    pub inner: Arc<KoopmanModel>,
}

fn out3<'py>(py: Python<'py>, v: Vec<f64>, a: usize, b: usize, c: usize) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_vec((a, b, c), v).expect("operator buffer sizes are checked at load").into_pyarray(py)
}

#[pymethods]
impl PyKoopmanModel {
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyMakoResult<Self> {
        let m = py.detach(|| KoopmanModel::load(&path))?;
        Ok(PyKoopmanModel { inner: Arc::new(m) })
    }

    #[staticmethod]
    #[pyo3(signature = (data, label="<bytes>"))]
    fn from_bytes(data: &[u8], label: &str) -> PyMakoResult<Self> {
        Ok(PyKoopmanModel { inner: Arc::new(KoopmanModel::from_bytes(data, label)?) })
    }

    #[getter]
    fn n(&self) -> usize {
        self.inner.n
    }
    #[getter]
    fn m(&self) -> usize {
        self.inner.m
    }
    #[getter]
    fn h(&self) -> usize {
        self.inner.h
    }
    #[getter]
    fn num_tasks(&self) -> usize {
        self.inner.num_tasks
    }
    #[getter]
    fn system(&self) -> String {
        self.inner.system.clone()
    }
    #[getter]
    fn kind(&self) -> String {
        self.inner.kind.clone()
    }
    #[getter]
    fn path(&self) -> String {
        self.inner.path.clone()
    }
    #[getter]
    fn encoder_widths(&self) -> Vec<usize> {
        self.inner.encoder_widths.clone()
    }
    /// The system description the file carries (JSON), or None.
    #[getter]
    fn spec(&self) -> PyMakoResult<Option<String>> {
        Ok(self.inner.spec()?.map(|s| s.to_json_string()))
    }

    #[getter]
    fn metadata(&self) -> std::collections::BTreeMap<String, String> {
        self.inner.metadata.clone()
    }
    #[getter]
    fn x_mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.x_mean.clone())
    }
    #[getter]
    fn x_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.x_std.clone())
    }
    #[getter]
    fn u_mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.u_mean.clone())
    }
    #[getter]
    fn u_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.u_std.clone())
    }

    /// Encode physical states, rows of a (k, n) array.
    fn encode_rows<'py>(&self, py: Python<'py>, x: PyReadonlyArray2<'_, f64>) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let (v, rows, cols) = vec2(&x);
        check_cols("x", cols, self.inner.n, rows)?;
        let mut out = Vec::with_capacity(rows * self.inner.h);
        for r in 0..rows {
            out.extend(self.inner.encode(&v[r * cols..(r + 1) * cols])?);
        }
        out2(py, out, rows, self.inner.h)
    }

    /// Encode already-normalized states (rows of a (k, n) array).
    fn encode_normalized_rows<'py>(&self, py: Python<'py>, x: PyReadonlyArray2<'_, f64>) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let (v, rows, cols) = vec2(&x);
        check_cols("x", cols, self.inner.n, rows)?;
        let mut out = Vec::with_capacity(rows * self.inner.h);
        for r in 0..rows {
            out.extend(self.inner.encode_normalized(&v[r * cols..(r + 1) * cols])?);
        }
        out2(py, out, rows, self.inner.h)
    }

    fn mean_operators<'py>(
        &self,
        py: Python<'py>,
    ) -> PyMakoResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        let (a, b, c) = self.inner.mean_operators();
        let (n, m, h) = (self.inner.n, self.inner.m, self.inner.h);
        Ok((out2(py, a, h, h)?, out2(py, b, h, m)?, out2(py, c, n, h)?))
    }

    /// The `rls` law's lifted (A, B, moment): (p, p), (p, m), (p+m, p+m), p = n + h + 1; None
    /// when the file carries none.
    #[allow(clippy::type_complexity)]
    fn lifted_operators<'py>(
        &self,
        py: Python<'py>,
    ) -> PyMakoResult<Option<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)>> {
        let k = &self.inner;
        let Some(l) = &k.lifted else { return Ok(None) };
        let p = k.lifted_dim();
        Ok(Some((out2(py, l.a.clone(), p, p)?, out2(py, l.b.clone(), p, k.m)?, out2(py, l.moment.clone(), p + k.m, p + k.m)?)))
    }

    /// All task operators as (N, h, h), (N, h, m), (N, n, h).
    fn task_operators<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>) {
        let k = &self.inner;
        (
            out3(py, k.a.clone(), k.num_tasks, k.h, k.h),
            out3(py, k.b.clone(), k.num_tasks, k.h, k.m),
            out3(py, k.c.clone(), k.num_tasks, k.n, k.h),
        )
    }

    /// Normalized multi-step prediction of task `task`: x̂_1..x̂_T for x̄_0 and ū (T, m).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        task: usize,
        xbar0: PyReadonlyArray1<'_, f64>,
        ubar: PyReadonlyArray2<'_, f64>,
    ) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let (u, rows, cols) = vec2(&ubar);
        check_cols("u", cols, self.inner.m, rows)?;
        let out = self.inner.predict(task, &vec1(&xbar0), &u)?;
        out2(py, out, rows, self.inner.n)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyKoopmanModel>()?;
    Ok(())
}
