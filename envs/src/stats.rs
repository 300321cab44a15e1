//! Order statistics shared by the baselines here and the benches of the `orla` binary.

/// The median of `values`, in any order: the middle value of an odd count, the mean of the two
/// middle values of an even count; `None` when `values` is empty.
///
/// Never panics. Values are ordered by [`f64::total_cmp`], so a NaN does not break the sort: a
/// positive NaN orders above every number (a negative one below), and the median is NaN only when
/// a NaN is one of the middle values.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(sorted[n / 2]),
        _ => Some((sorted[n / 2 - 1] + sorted[n / 2]) / 2.0),
    }
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_an_odd_count_is_the_middle_value() {
        assert_eq!(median(&[3.0]), Some(3.0));
        assert_eq!(median(&[1.0, 2.0, 10.0]), Some(2.0));
    }

    #[test]
    fn median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(&[1.0, 2.0]), Some(1.5));
        assert_eq!(median(&[1.0, 2.0, 4.0, 10.0]), Some(3.0));
    }

    #[test]
    fn median_of_nothing_is_none() {
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn median_sorts_unsorted_input_and_leaves_it_as_it_was() {
        let values = [10.0, -1.0, 4.0, 2.0, 7.0];
        assert_eq!(median(&values), Some(4.0));
        assert_eq!(median(&[4.0, 1.0, 10.0, 2.0]), Some(3.0));
        assert_eq!(values, [10.0, -1.0, 4.0, 2.0, 7.0]);
    }

    #[test]
    fn median_with_nan_does_not_panic_and_orders_it_last() {
        assert_eq!(median(&[f64::NAN, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[1.0, f64::NAN, 2.0, 3.0, f64::NAN]), Some(3.0));
        assert!(median(&[1.0, f64::NAN]).unwrap().is_nan());
        assert!(median(&[f64::NAN]).unwrap().is_nan());
        assert_eq!(median(&[f64::NEG_INFINITY, 0.0, f64::INFINITY]), Some(0.0));
    }
}
